"""Tests for evf_rl.modules.tracking (object_track_features, TrackingExperienceEncoder)."""

from __future__ import annotations

import pytest
import torch

from evf_rl.modules import TrackingExperienceEncoder, object_track_features
from evf_rl.modules.tracking import benchmark_pusher_rgb

TABLE = torch.tensor([112, 112, 118]) / 255.0
RED = torch.tensor([0.93, 0.27, 0.22])


def _frame(S=32, obj=(8, 14, 18, 22), pusher=None):
    """A table frame with an axis-aligned object box (rows r0:r1, cols c0:c1) and an optional pusher box."""
    x = TABLE.view(3, 1, 1).repeat(1, S, S)
    r0, r1, c0, c1 = obj
    x[:, r0:r1, c0:c1] = RED.view(3, 1, 1)
    if pusher is not None:
        r0, r1, c0, c1 = pusher
        x[:, r0:r1, c0:c1] = torch.tensor(benchmark_pusher_rgb()).view(3, 1, 1)
    return x


def _centre(idx, S):
    return -1 + 2 * (idx) / (S - 1)


def test_moments_of_a_box_and_the_pusher_are_separated():
    f = object_track_features(_frame(pusher=(20, 24, 4, 8)))
    area, u, v, suu, svv, suv, parea, pu, pv, du, dv = f.tolist()
    assert u == pytest.approx(_centre(19.5, 32), abs=1e-5) and v == pytest.approx(_centre(10.5, 32), abs=1e-5)
    assert pu == pytest.approx(_centre(5.5, 32), abs=1e-5) and pv == pytest.approx(_centre(21.5, 32), abs=1e-5)
    assert area == pytest.approx(10 * 24 / 1024, abs=1e-5) and parea == pytest.approx(10 * 16 / 1024, abs=1e-5)
    assert (du, dv) == pytest.approx((pu - u, pv - v), abs=1e-6)
    # a box 6 rows x 4 columns is taller than wide and axis-aligned
    assert svv > suu > 0 and suv == pytest.approx(0, abs=1e-6)


def test_pusher_over_table_edge_pixels_are_not_object():
    x = _frame(pusher=(20, 24, 4, 8))
    mixed = 0.5 * TABLE + 0.5 * torch.tensor(benchmark_pusher_rgb())  # an anti-aliased pusher edge
    x[:, 19, 4:8] = mixed.view(3, 1)
    ref = object_track_features(_frame(pusher=(20, 24, 4, 8)))
    torch.testing.assert_close(object_track_features(x)[:6], ref[:6])


def test_translation_moves_the_centroid_and_keeps_the_shape_moments():
    a = object_track_features(_frame(obj=(8, 14, 10, 14)))
    b = object_track_features(_frame(obj=(10, 16, 13, 17)))
    assert b[1] - a[1] == pytest.approx(2 * 3 / 31, abs=1e-5) and b[2] - a[2] == pytest.approx(2 * 2 / 31, abs=1e-5)
    torch.testing.assert_close(a[[0, 3, 4, 5]], b[[0, 3, 4, 5]])


def test_rotation_shows_in_the_cross_moment():
    S = 32
    v, u = torch.meshgrid(torch.arange(S), torch.arange(S), indexing="ij")
    x = TABLE.view(3, 1, 1).repeat(1, S, S)
    diagonal = ((u - v).abs() <= 1) & (u > 8) & (u < 24)
    x[:, diagonal] = RED.view(3, 1)
    f = object_track_features(x)
    assert f[5] > 0.5 * f[3] > 0  # an object along the main diagonal: σ_uv > 0


def test_empty_frame_gives_zero_area_and_centroid_and_bad_shape_is_refused():
    f = object_track_features(TABLE.view(3, 1, 1).repeat(1, 16, 16))
    assert torch.equal(f, torch.zeros(11))
    with pytest.raises(ValueError, match=r"\[\.\.\., 3, H, W\]"):
        object_track_features(torch.rand(1, 16, 16))


def test_encoder_reads_motion_not_identity():
    torch.manual_seed(0)
    enc = TrackingExperienceEncoder(context_dim=2, image_size=32, feature_dim=8, hidden_dim=8)
    still = torch.stack([_frame()] * 4)  # [T, 3, S, S]
    moving = torch.stack([_frame(obj=(8, 14, 18 - k, 22 - k)) for k in range(4)])
    loc_still = enc(still[None, None])[0]
    loc_moving = enc(moving[None, None])[0]
    assert not torch.allclose(loc_still, loc_moving)
    # the same video twice in the support set: the mean over videos equals one copy
    torch.testing.assert_close(enc(torch.stack([moving, moving])[None])[0], loc_moving)
    with pytest.raises(ValueError, match="channels=3"):
        TrackingExperienceEncoder(channels=1)


def _l_shape(theta: float, centre=(0.0, 0.0), S=32, up=4) -> torch.Tensor:
    """An L-shaped object turned counter-clockwise (in the picture) by theta, area-averaged from S*up px."""
    import math

    n = S * up
    v, u = torch.meshgrid(torch.linspace(-1, 1, n), torch.linspace(-1, 1, n), indexing="ij")
    x, y = u - centre[0], -(v - centre[1])  # y up in the picture
    c, s = math.cos(theta), math.sin(theta)
    xr, yr = c * x + s * y, -s * x + c * y  # the point in the shape's own frame
    m = ((xr.abs() < 0.4) & (yr.abs() < 0.1)) | ((xr > 0.2) & (xr < 0.4) & (yr > -0.1) & (yr < 0.35))
    return torch.nn.functional.avg_pool2d(m.float()[None, None], up)[0, 0]


def test_track_rotation_follows_a_turning_and_moving_object():
    import math

    from evf_rl.modules.tracking import track_rotation

    degrees = [0, 3, 7, 12, 16, 15, 10, 4]
    masks = torch.stack([_l_shape(math.radians(d), centre=(0.05 * k, -0.03 * k)) for k, d in enumerate(degrees)])
    est = torch.rad2deg(track_rotation(masks[None]))[0]
    assert est[0] == 0
    torch.testing.assert_close(est, torch.tensor(degrees, dtype=torch.float32), atol=1.5, rtol=0)
    # clockwise turns come out negative
    est_cw = torch.rad2deg(track_rotation(masks.flip(-1)[None]))[0]
    torch.testing.assert_close(est_cw, -torch.tensor(degrees, dtype=torch.float32), atol=1.5, rtol=0)


@pytest.mark.parametrize("degrees", [-150, -40, 0, 75, 170])
def test_register_orientation_finds_a_large_turn_of_an_asymmetric_shape(degrees):
    import math

    from evf_rl.modules.tracking import register_orientation

    ref = _l_shape(0.0)[None]
    turned = _l_shape(math.radians(degrees), centre=(0.1, -0.05))[None]
    est = math.degrees(register_orientation(ref, turned).item())
    assert abs((est - degrees + 180) % 360 - 180) < 2.0


def test_features_are_expressed_in_the_reference_orientation():
    """The same pushed motion seen in a turned copy of the scene gives the same features."""
    import math

    torch.manual_seed(0)
    enc = TrackingExperienceEncoder(context_dim=2, image_size=32, feature_dim=8, hidden_dim=8, query_frames=2)

    def video(turn):  # an L shape sliding right and turning, the whole picture turned by `turn`
        frames = []
        for k in range(5):
            m = _l_shape(turn + math.radians(4 * k), centre=(0.04 * k * math.cos(turn), -0.04 * k * math.sin(turn)))
            frames.append(TABLE.view(3, 1, 1) * (1 - m) + RED.view(3, 1, 1) * m)
        return torch.stack(frames)

    a, b = video(0.0), video(math.radians(90))
    fa = enc.track_features(a[None, None], a[None, 0])
    # b seen from a's orientation: registration finds the 90° turn and undoes it
    fab = enc.track_features(b[None, None], a[None, 0])
    torch.testing.assert_close(fab, fa, atol=0.05, rtol=0)
    # b in its own orientation: the displacement points another way, the turn and area agree
    fb = enc.track_features(b[None, None], b[None, 0])
    assert not torch.allclose(fb, fa, atol=0.05)
    torch.testing.assert_close(fb[..., :2], fa[..., :2], atol=0.05, rtol=0)
    loc = enc(b[None, None], None, a[None, :2])[0]
    assert loc.shape == (1, 2)
