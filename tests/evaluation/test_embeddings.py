"""Tests for evf_rl.evaluation.embeddings: retrieval scores of E(c|S) and the t-SNE jobs, with stand-in
encoders (end to end with a trained EVF in test_prediction.py)."""

from __future__ import annotations

import torch

from evf_rl.evaluation.embeddings import context_embeddings
from evf_rl.evaluation.methods import Method


class _Encoder(torch.nn.Module):
    """A stand-in EVF model: c is the mean brightness of each support video (or a constant)."""

    def __init__(self, constant: bool = False) -> None:
        super().__init__()
        self.constant = constant

    def encode_context(self, pixels: torch.Tensor, action: torch.Tensor | None):
        loc = pixels.float().mean(dim=(-1, -2, -3, -4))  # [B, M]
        loc = torch.zeros_like(loc) if self.constant else loc
        return loc, torch.ones_like(loc)


def test_each_evf_gets_retrieval_scores_and_a_tsne_job_unless_its_embeddings_are_all_alike(tiny_dataset, tmp_path):
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=5, support_size=0, with_actions=True)
    objects = ds.object_ids[:2]
    methods = [Method("EVF", "EVF", model=_Encoder()), Method("EVF (flat)", "EVF", model=_Encoder(constant=True))]
    notes: list[str] = []
    retrieval, jobs = context_embeddings(methods, ds, objects, out=tmp_path, device=torch.device("cpu"),
                                         support_size=2, support_length=5, retrieval_sets=2, seed=0, notes=notes)
    assert set(retrieval) == {"EVF", "EVF (flat)"}
    entry = retrieval["EVF"]
    assert entry["num_embeddings"] == 4 and entry["sets_per_object"] == {str(o): 2 for o in objects}
    assert 0.0 <= entry["same_object"] <= 1.0 and entry["metric"] == "euclidean"
    (job,) = jobs  # the first EVF only: the other's 4 embeddings are identical
    key, emb, colour, path = job
    assert key == "tsne" and path == tmp_path / "tsne.png" and emb.shape == (4, 2)
    assert colour["object"] == [str(o) for o in objects for _ in range(2)] and "family" in colour
    assert any("EVF (flat): t-SNE skipped (all 4 context embeddings are identical" in n for n in notes)


def test_without_an_evf_or_retrieval_sets_the_embeddings_are_skipped_with_a_note(tiny_dataset, tmp_path):
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=5, support_size=0)
    notes: list[str] = []
    kw = dict(out=tmp_path, device=torch.device("cpu"), support_size=2, support_length=5, seed=0, notes=notes)
    assert context_embeddings([], ds, ds.object_ids, retrieval_sets=2, **kw) == (
        {"note": "no EVF run given (or selected): context t-SNE and retrieval skipped"}, [])
    evf = Method("EVF", "EVF", model=_Encoder())
    assert context_embeddings([evf], ds, ds.object_ids, retrieval_sets=0, **kw) == (
        {"note": "retrieval_sets=0: skipped"}, [])
    assert len(notes) == 2 and notes[1] == "retrieval_sets=0: context t-SNE and retrieval skipped"
