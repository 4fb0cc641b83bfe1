"""ObjectSpec serialisation, footprints and the omnipush-sim catalogue."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evf_rl.envs.objects import FAMILIES, ObjectSpec, catalogue, footprint_parts


def test_object_spec_json_round_trip():
    spec = ObjectSpec(name="t", family="T", params={"bar": 0.1, "bar_thickness": 0.03, "stem": 0.05,
                                                     "stem_width": 0.03},
                      rgba=(0.1, 0.2, 0.3, 1.0), weights=[(0.01, -0.02, 0.1), (0.0, 0.01, 0.05)], friction=0.3)
    again = ObjectSpec.from_json(spec.to_json())
    assert again == spec
    assert ObjectSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    assert again.com_offset == pytest.approx(spec.com_offset)
    assert spec.total_mass == pytest.approx(spec.mass + 0.15)


def test_object_spec_rejects_bad_fields():
    with pytest.raises(ValueError, match="family"):
        ObjectSpec(name="x", family="sphere", params={})
    with pytest.raises(ValueError, match="weights"):
        ObjectSpec(name="x", family="box", params={"width": 0.05, "length": 0.05}, weights=[(0.0, 0.1)])


@pytest.mark.parametrize("family", FAMILIES)
def test_footprints_are_centred_convex_parts(family):
    spec = next(o for o in catalogue().objects if o.family == family)
    parts = footprint_parts(spec.family, spec.params)
    area = centroid = 0.0
    for p in parts:
        # counter-clockwise convex: every cross product of consecutive edges is positive
        e = np.roll(p, -1, 0) - p
        assert np.all(e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1) > -1e-12)
        x, y = p[:, 0], p[:, 1]
        cross = x * np.roll(y, -1) - np.roll(x, -1) * y
        area += cross.sum() / 2
        centroid = centroid + np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / 6
    np.testing.assert_allclose(centroid / area, 0.0, atol=1e-9)
    assert 0.02 < spec.footprint_radius < 0.09


def test_catalogue_sizes_splits_and_determinism():
    cat = catalogue("omnipush-sim")
    assert len(cat) >= 70
    seen, unseen = cat.split("seen"), cat.split("unseen")
    assert len(seen) == 50 and len(unseen) == 20 and not set(seen) & set(unseen)
    assert cat.split("all") == list(range(len(cat)))
    assert {o.family for o in cat.objects} == set(FAMILIES)
    assert len({o.name for o in cat.objects}) == len(cat)
    from evf_rl.envs import objects

    assert objects._omnipush_sim().objects == cat.objects  # rebuilt from scratch: identical
    with pytest.raises(ValueError, match="unknown catalogue"):
        catalogue("nope")


def test_catalogue_has_look_alikes_with_different_hidden_properties():
    cat = catalogue()
    pairs = cat.look_alike_pairs()
    assert len(pairs) >= 10
    seen = set(cat.split("seen"))
    assert any(a in seen for a, _ in pairs) and any(a not in seen for a, _ in pairs)
    for a, b in pairs:
        sa, sb = cat.objects[a], cat.objects[b]
        assert sa.appearance() == sb.appearance()
        assert (sa.weights, sa.mass, sa.friction) != (sb.weights, sb.mass, sb.friction)


def test_unseen_shapes_do_not_occur_among_seen():
    cat = catalogue()
    seen = [cat.objects[i] for i in cat.split("seen")]
    for i in cat.split("unseen"):
        u = cat.objects[i]
        for s in seen:
            if s.family == u.family:
                assert s.params != u.params
                if u.family == "omni":
                    assert s.params["sides"] != u.params["sides"]
