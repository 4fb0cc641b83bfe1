"""One label rule for the methods of evaluate and plan."""

from __future__ import annotations

from pathlib import Path

from evf_rl.evaluation.methods import Method, unique_labels


def test_repeated_names_get_the_run_name_then_a_number():
    ms = [Method("EVF", "EVF", Path("a/evf-cpu")), Method("EVF", "EVF", Path("b/evf-teacher")),
          Method("SAVP", "SAVP", Path("a/savp")), Method("oracle", "oracle", Path("a/o")),
          Method("oracle", "oracle", Path("b/o"))]
    labels = [m.label for m in unique_labels(ms)]
    assert labels == ["EVF (evf-cpu)", "EVF (evf-teacher)", "SAVP", "oracle (o)", "oracle (o) #2"]
    assert Method("SAVP-F", "SAVP-F").adapts and not Method("EVF", "EVF").adapts
    averaged = [Method("SAVP", "SAVP", Path("runs/savp-a")), Method("SAVP", "SAVP", Path("runs/savp-a/ema")),
                Method("SAVP", "SAVP", Path("runs/savp-b/ema"))]  # a run's weight average, RUN/ema
    assert [m.label for m in unique_labels(averaged)] == ["SAVP (savp-a)", "SAVP (savp-a/ema)", "SAVP (savp-b/ema)"]
