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
    assert len(pairs) == 35  # every visible shape comes exactly twice
    assert sorted(i for pair in pairs for i in pair) == list(range(len(cat)))
    seen = set(cat.split("seen"))
    for a, b in pairs:
        assert (a in seen) == (b in seen)  # twins share a split: appearance never identifies dynamics there
        sa, sb = cat.objects[a], cat.objects[b]
        assert sa.appearance() == sb.appearance()
        assert abs(sa.pusher_friction - sb.pusher_friction) >= 0.4 - 1e-9
        assert not np.allclose(sa.hidden_properties(), sb.hidden_properties())


def test_hidden_weights_are_heavy_far_out_and_inside_the_footprint():
    from evf_rl.envs.objects import _inside

    for spec in catalogue().objects:
        assert 0.08 <= spec.mass <= 0.15 and 0.1 <= spec.pusher_friction <= 0.9
        assert 1 <= len(spec.weights) <= 2
        ratio = sum(w[2] for w in spec.weights) / spec.mass
        assert 1.5 - 1e-3 <= ratio <= 4.0 + 1e-3, spec.name
        for x, y, _ in spec.weights:
            assert np.hypot(x, y) >= 0.55 * spec.footprint_radius - 1e-4, spec.name
            assert _inside(spec.parts, np.array([x, y])), spec.name
        assert np.hypot(*spec.com_offset) >= 0.3 * spec.footprint_radius - 1e-4, spec.name


def test_twins_are_not_the_same_object_turned():
    """A twin's centre of mass is no rotational symmetry of the shape away from the other's."""
    from evf_rl.envs.objects import _distinct, _rotational_symmetries

    cat = catalogue()
    for a, b in cat.look_alike_pairs():
        sa, sb = cat.objects[a], cat.objects[b]
        sym = _rotational_symmetries(sa.family, sa.parts)
        assert _distinct(np.array(sa.com_offset), np.array(sb.com_offset), sym), (sa.name, sb.name)
    box = next(o for o in cat.objects if o.family == "box")
    ellipse = next(o for o in cat.objects if o.family == "ellipse")
    tri = next(o for o in cat.objects if o.family == "triangle")
    assert _rotational_symmetries("box", box.parts) == pytest.approx([0.0, np.pi])
    assert _rotational_symmetries("ellipse", ellipse.parts) == pytest.approx([0.0, np.pi])
    assert _rotational_symmetries("triangle", tri.parts) == [0.0]
    assert _rotational_symmetries("cylinder", []) is None
    # a weight turned by 180 degrees in a box is the same object; mirrored in an axis it is not
    assert not _distinct(np.array([0.01, 0.02]), np.array([-0.01, -0.02]), [0.0, np.pi])
    assert _distinct(np.array([0.01, 0.02]), np.array([0.01, -0.02]), [0.0, np.pi])


def test_hidden_properties_are_normalised_and_reach_the_physics():
    from evf_rl.envs.pushing import PushingPhysics

    spec = ObjectSpec(name="b", family="box", params={"width": 0.08, "length": 0.06}, mass=0.1,
                      weights=[(0.03, 0.0, 0.2)], pusher_friction=0.55)
    cx, cy = spec.com_offset
    np.testing.assert_allclose(spec.hidden_properties(),
                               [cx / spec.footprint_radius, cy / spec.footprint_radius, 2.0 / 4, 0.55], rtol=1e-6)
    physics = PushingPhysics.from_spec(spec)
    pusher = physics.model.name2id("pusher", "geom")
    assert physics.model.geom_friction[pusher, 0] == pytest.approx(0.55)
    assert physics.model.geom_priority[pusher] > max(
        physics.model.geom_priority[physics.model.name2id(n, "geom")] for n in ("floor", "object_part0"))
    with pytest.raises(ValueError, match="pusher_friction"):
        ObjectSpec(name="x", family="box", params={"width": 0.05, "length": 0.05}, pusher_friction=-0.1)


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


def test_larger_catalogues_keep_the_split_rule_and_the_default_prefix():
    small, big = catalogue("omnipush-sim"), catalogue("omnipush-sim:250")
    assert catalogue("omnipush-sim:70") is small and big.name == "omnipush-sim:250"
    assert len(big) == 250 and len(big.split("seen")) == 178 and len(big.split("unseen")) == 72
    assert big.objects[:50] == small.objects[:50]  # the same seen shapes first
    seen_keys = {(o.family, json.dumps(o.params, sort_keys=True)) for o in (big.objects[i] for i in big.split("seen"))}
    assert not any((o.family, json.dumps(o.params, sort_keys=True)) in seen_keys
                   for o in (big.objects[i] for i in big.split("unseen")))
    for bad in ("omnipush-sim:13", "omnipush-sim:8", "omnipush-sim:lots", "nope:70"):
        with pytest.raises(ValueError):
            catalogue(bad)
