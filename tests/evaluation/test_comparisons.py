"""Tests for evf_rl.evaluation.comparisons on hand-computed cases: the paired differences to SAVP and the
batch of the support-swap test. (The swap itself runs end to end in test_prediction.py.)"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from evf_rl.evaluation.comparisons import paired_differences, with_context_of
from evf_rl.evaluation.methods import Method
from evf_rl.evaluation.sampling import VARIANTS


def _values(per_clip: list[float], per_step: list[list[float]]) -> dict:
    out = {(2, v, "psnr"): np.asarray(per_clip) for v in VARIANTS}
    out["per_step", "psnr"] = np.asarray(per_step)
    return out


def test_every_method_is_paired_with_savp_and_evf_gets_its_share_of_the_oracles_gain():
    """Per clip EVF gains 1 dB over SAVP and the oracle 2 dB (on the second frame only): a share of 0.5."""
    methods = [Method("SAVP", "SAVP"), Method("EVF", "EVF"), Method("oracle", "oracle")]
    savp = [[30.0, 30.0], [31.0, 31.0], [32.0, 32.0]]
    values = {"SAVP": _values([30.0, 31.0, 32.0], savp),
              "EVF": _values([31.0, 32.0, 33.0], [[a, b + 2.0] for a, b in savp]),
              "oracle": _values([32.0, 33.0, 34.0], [[a, b + 4.0] for a, b in savp])}
    notes: list[str] = []
    out = paired_differences(methods, values, horizons=(2,), metrics=("psnr",), notes=notes, num_resamples=200,
                             confidence=0.9, seed=0)
    assert out["reference"] == "SAVP" and not notes
    for variant in VARIANTS:
        block = out["horizons"]["2"][variant]["psnr"]
        assert sorted(block) == ["EVF - SAVP", "oracle - SAVP"]
        assert (block["EVF - SAVP"]["mean"], block["EVF - SAVP"]["ci_low"], block["EVF - SAVP"]["ci_high"]) == \
            pytest.approx((1.0, 1.0, 1.0))
        assert block["oracle - SAVP"]["mean"] == pytest.approx(2.0) and block["oracle - SAVP"]["n"] == 3
        share = out["share_of_oracle_gain"]["2"][variant]["psnr"]["EVF / oracle"]
        assert share["share"] == pytest.approx(0.5) and share["stable"]
    frames = out["per_frame"]["psnr"]["EVF - SAVP"]
    assert [f["mean"] for f in frames] == pytest.approx([0.0, 2.0])
    assert out["frame_windows"]["1"]["psnr"]["oracle - SAVP"]["mean"] == pytest.approx(0.0)
    assert out["frame_windows"]["2"]["psnr"]["oracle - SAVP"]["mean"] == pytest.approx(4.0)


def test_without_savp_the_paired_differences_are_skipped_with_a_note():
    notes: list[str] = []
    out = paired_differences([Method("EVF", "EVF")], {"EVF": _values([1.0], [[1.0, 1.0]])}, horizons=(2,),
                             metrics=("psnr",), notes=notes, num_resamples=10, confidence=0.9, seed=0)
    assert out["reference"] is None and notes == [out["note"]] and "no SAVP" in out["note"]
    assert "horizons" not in out


def test_the_swapped_batch_takes_the_others_support_set_and_properties_and_keeps_its_queries():
    td = TensorDict({"query": {"pixels": torch.zeros(2, 3, 3, 4, 4, dtype=torch.uint8)},
                     "support": {"pixels": torch.zeros(2, 1, 2, 3, 4, 4, dtype=torch.uint8),
                                 "action": torch.zeros(2, 1, 2, 4)},
                     "object_properties": torch.zeros(2, 3), "look_alike_properties": torch.zeros(2, 3)}, [2])
    other = TensorDict({"support": {"pixels": torch.full((1, 1, 2, 3, 4, 4), 7, dtype=torch.uint8),
                                    "action": torch.ones(1, 1, 2, 4)},
                        "look_alike_properties": torch.full((1, 3), 0.5)}, [1])
    swapped = with_context_of(td, other, torch.tensor([[1.0, 2.0, 3.0]]))
    assert (swapped["support", "pixels"] == 7).all() and (swapped["support", "action"] == 1).all()
    assert swapped["object_properties"].tolist() == [[1.0, 2.0, 3.0]] * 2
    assert (swapped["look_alike_properties"] == 0.5).all()
    assert torch.equal(swapped["query", "pixels"], td["query", "pixels"])
    assert (td["support", "pixels"] == 0).all() and (td["object_properties"] == 0).all()  # a clone: td is kept
    kept = with_context_of(td, other, None)  # no properties given: the object's own stay
    assert (kept["object_properties"] == 0).all() and (kept["support", "pixels"] == 7).all()
