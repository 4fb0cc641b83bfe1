"""The support-set rules of visual MPC (evf_rl.modules.planners.experience)."""

from __future__ import annotations

import pytest
import torch

from evf_rl.modules.planners import SupportSet
from evf_rl.modules.planners.experience import resize_frames


def _video(value: int, T: int = 4, S: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.full((T, 3, S, S), value, dtype=torch.uint8), torch.full((T, 4), float(value))


def _firsts(support) -> list[int]:
    return [int(v[0, 0, 0, 0]) for v in support[0]]


def test_resize_frames_area_downsamples_and_quantises_floats():
    frames = torch.zeros(2, 3, 16, 16)
    frames[..., :8, :8] = 1.0  # one quarter white: each 8 px block's mean at 8 px
    out = resize_frames(frames, 8)
    assert out.dtype == torch.uint8 and out.shape == (2, 3, 8, 8)
    assert int(out[0, 0, 0, 0]) == 255 and int(out[0, 0, 7, 7]) == 0
    assert int(resize_frames(frames, 1)[0, 0, 0, 0]) == round(255 / 4)  # the area mean
    with pytest.raises(ValueError, match="12 px cannot be area-downsampled to the model's 8 px"):
        resize_frames(torch.zeros(1, 3, 12, 12), 8)


def test_prepare_checks_the_layout_and_the_actions_a_model_needs():
    plain = SupportSet(image_size=8)
    pixels, actions = plain.prepare(torch.zeros(2, 5, 3, 16, 16, dtype=torch.uint8))
    assert pixels.shape == (2, 5, 3, 8, 8) and actions is None
    with pytest.raises(ValueError, match=r"support pixels: expected \[M, T_s, 3, S, S\], got \[5, 3, 16, 16\]"):
        plain.prepare(torch.zeros(5, 3, 16, 16))
    with pytest.raises(ValueError, match="this model reads support actions"):
        SupportSet(image_size=8, reads_actions=True).prepare(torch.zeros(2, 5, 3, 8, 8))
    with pytest.raises(ValueError, match="this model reads support actions"):  # checked when the policy binds it
        SupportSet(torch.zeros(2, 5, 3, 8, 8)).bind(image_size=8, reads_actions=True)
    with pytest.raises(ValueError, match="bound to 8 px, the model is 16 px"):
        plain.bind(image_size=16)
    with pytest.raises(RuntimeError, match="bind"):
        SupportSet().prepare(torch.zeros(2, 5, 3, 8, 8))
    assert plain.prepare(None) is None
    with pytest.raises(ValueError, match="max_support must be None or >= 1, got 0"):
        SupportSet(max_support=0)
    with pytest.raises(ValueError, match="support_length must be >= 2, got 1"):
        SupportSet(length=1)


def test_record_keeps_the_last_frames_and_skips_a_short_push():
    support = SupportSet(image_size=8, reads_actions=True, length=3)
    frames, actions = _video(7, T=5)
    actions = actions * torch.arange(5.0)[:, None]
    pixels, kept = support.record(frames, actions)
    assert pixels.shape == (3, 3, 8, 8) and pixels.dtype == torch.uint8
    torch.testing.assert_close(kept, actions[-3:])
    assert support.record(*_video(7, T=2)) is None


def test_join_appends_recorded_videos_and_keeps_the_most_recent():
    given = (torch.zeros(2, 4, 3, 8, 8, dtype=torch.uint8), torch.zeros(2, 4, 4))
    recorded = [tuple(resize_frames(x, 8) if i == 0 else x for i, x in enumerate(_video(v))) for v in (1, 2, 3)]
    both = SupportSet(image_size=8, reads_actions=True).join(given, recorded)
    assert both[0].shape[0] == 5 and _firsts(both) == [0, 0, 1, 2, 3]
    capped = SupportSet(image_size=8, reads_actions=True, max_support=2).join(given, recorded)
    assert _firsts(capped) == [2, 3] and capped[1][:, 0, 0].tolist() == [2.0, 3.0]
    assert SupportSet(image_size=8).join(None, recorded)[1] is None  # actions only for a model reading them
    assert SupportSet(image_size=8, reads_actions=True).join(given, []) is given


def test_each_env_keeps_its_own_online_pushes_and_restarts_at_its_episode_start():
    support = SupportSet(_video(9, T=3)[0][None], online=True, max_support=3,
                         length=3).bind(image_size=8)
    for index in (0, 1):
        support.start_episode(index)
    support.observe(0, *_video(1))
    support.observe(0, *_video(2))
    support.observe(1, *_video(5))
    support.observe(1, *_video(6, T=2))  # shorter than length: not recorded
    assert _firsts(support.get(0)) == [9, 1, 2] and _firsts(support.get(1)) == [9, 5]
    support.observe(0, *_video(3))
    assert _firsts(support.get(0)) == [1, 2, 3]  # the most recent max_support
    support.start_episode(0)
    assert _firsts(support.get(0)) == [9] and support.size(1) == 2  # env 1 unaffected
    offline = SupportSet(online=False).bind(image_size=8)
    offline.observe(0, *_video(1))
    assert offline.get(0) is None and offline.size(0) == 0


def test_given_videos_per_env_and_versions_that_change_with_the_videos():
    support = SupportSet(_video(1)[0][None]).bind(image_size=8)
    support.set_given(_video(4)[0][None], index=1)
    assert _firsts(support.get(0)) == [1] and _firsts(support.get(1)) == [4] and _firsts(support.get(7)) == [1]
    v0, v1 = support.version(0), support.version(1)
    support.set_given(_video(5)[0][None], index=1)
    assert support.version(0) == v0 and support.version(1) != v1  # only env 1's videos changed
    support.set_given(_video(2)[0][None])  # every env: env 1's own set is forgotten
    assert _firsts(support.get(1)) == [2] and support.version(0) != v0
    assert support.has_videos and not SupportSet().has_videos
