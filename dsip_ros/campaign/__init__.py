"""Evaluation campaigns: a grid of ``dsip run`` rows (``spec``), run as Ray tasks (``engine``),
gathered into one tidy table (``results``) and summarised with confidence intervals and figures
(``stats``, ``report``, ``figures``). docs/evaluation.md describes the whole."""
