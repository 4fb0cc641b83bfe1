"""Context embeddings of support sets: t-SNE and retrieval of the object from its embedding."""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from evf_rl.evaluation.clips import retrieval_sets as draw_retrieval_sets
from evf_rl.evaluation.clips import spec_labels
from evf_rl.evaluation.retrieval import retrieval_scores

__all__ = ["context_embeddings"]

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------- context embeddings


def context_embeddings(evf_methods, dataset, objects, *, out, device, support_size, support_length,
                       retrieval_sets, seed, notes
                       ) -> tuple[dict[str, Any], list[tuple[str, torch.Tensor, dict, Path]]]:
    """Retrieval scores of E(c|S) (into the results) and the t-SNE jobs ``(key, emb, colour, path)``
    (drawn later, after the results are written).

    Args:
        evf_methods: the EVF methods (their models' ``encode_context``).
        dataset, objects: the evaluation's dataset and objects.
        out: the output directory the t-SNE pictures will be drawn into.
        device: where the encoders run.
        support_size, support_length: ``M`` and ``T_s`` of each support set.
        retrieval_sets: disjoint support sets per object (:func:`~evf_rl.evaluation.clips.retrieval_sets`).
        seed: seeds the sets' draw.
        notes: collects what was skipped and why.

    Returns:
        ``(retrieval, jobs)``: label -> the :func:`~evf_rl.evaluation.retrieval_scores` entry (or a
        ``"note"``), and the t-SNE jobs (none for fewer than 4 embeddings or identical ones).
    """

    if not evf_methods:
        note = "no EVF run given (or selected): context t-SNE and retrieval skipped"
        notes.append(note)
        return {"note": note}, []
    if retrieval_sets < 1:
        notes.append("retrieval_sets=0: context t-SNE and retrieval skipped")
        return {"note": "retrieval_sets=0: skipped"}, []
    sets = {o: draw_retrieval_sets(dataset, o, size=support_size, length=support_length, num_sets=retrieval_sets,
                                   seed=seed) for o in objects}
    sets = {o: s for o, s in sets.items() if len(s)}
    labels_of = {o: spec_labels(dataset, o) for o in sets}
    retrieval: dict[str, Any] = {}
    jobs: list[tuple[str, torch.Tensor, dict, Path]] = []
    for i, meth in enumerate(evf_methods):
        embs, oids = [], []
        with torch.inference_mode():
            for o, s in sets.items():
                td = dataset.load([o] * len(s), s[:, 0], s, clip_length=support_length,
                                  support_length=support_length).to(device)
                act = td["support", "action"] if getattr(meth.model, "support_action", False) else None
                loc, _ = meth.model.encode_context(td["support", "pixels"], act)
                embs.append(loc.float().cpu())
                oids += [o] * len(s)
        emb = torch.cat(embs) if embs else torch.zeros(0, 1)
        fams = [labels_of[o]["family"] for o in oids]
        entry: dict[str, Any] = {
            "num_embeddings": len(oids),
            "sets_per_object": {str(o): len(s) for o, s in sets.items()},
            "metric": "euclidean",
        }
        try:
            entry.update(retrieval_scores(emb, oids, fams, metric="euclidean"))
        except ValueError as err:
            entry["note"] = f"retrieval skipped: {err}"
            notes.append(f"{meth.label}: retrieval skipped ({err})")
        retrieval[meth.label] = entry
        if len(oids) >= 4 and float(emb.std(0).max()) == 0.0:
            notes.append(f"{meth.label}: t-SNE skipped (all {len(oids)} context embeddings are identical: "
                         "the experience encoder's output does not depend on the support set)")
        elif len(oids) >= 4:
            colour = {"family": fams, "object": [str(o) for o in oids]}
            for name in ("centre-of-mass offset (mm)", "extra mass (kg)", "gain", "mass (kg)", "friction"):
                vals = [labels_of[o].get(name) for o in oids]
                dup = any(np.array_equal(np.asarray(vals), np.asarray(c)) for c in colour.values())
                if all(v is not None for v in vals) and len(set(vals)) > 1 and not dup:
                    colour[name] = np.asarray(vals, np.float64)
            slug = "" if i == 0 else "_" + re.sub(r"[^A-Za-z0-9]+", "-", meth.label).strip("-")
            jobs.append((f"tsne{slug}", emb, colour, out / f"tsne{slug}.png"))
        else:
            notes.append(f"{meth.label}: t-SNE skipped ({len(oids)} embeddings, need 4)")
    return retrieval, jobs


