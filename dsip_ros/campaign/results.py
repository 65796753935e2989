"""One tidy row per run: ``OUT/results.parquet`` and ``OUT/results.csv``.

A row has the run's settings (``SETTING_COLUMNS``), its provenance (``commit``, ``dirty``,
``source_revision``, ``python``, ``pkg.<name>`` versions, ``machine.<key>``; from
``run_config.json``), every figure of its ``metrics.json`` (nested ones flattened with their
prefix and a dot: ``planner.fallbacks``, ``lockstep.plan_misses``, ``planner.planner_latency_ms.p99``;
lists as JSON text), and two derived columns: ``vehicles_due`` (departed + still waiting to enter)
and ``waiting_share`` (waiting to enter / due). Each run's ``timeseries.csv`` (the bridge's 10 s
log of active vehicles, mean time loss and mean speed) goes to ``OUT/timeseries.parquet`` with
the same settings columns.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from dsip_ros.campaign.engine import RowTask

SETTING_COLUMNS = ("layout", "density", "demand_scale", "demand_reading", "controller", "seed", "duration_s")
ROW_COLUMNS = ("row", "base_controller", "planner_params")
PROVENANCE_COLUMNS = ("commit", "dirty", "source_revision", "python")
RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"
TIMESERIES_PARQUET = "timeseries.parquet"
# metrics.json figures that repeat a setting (its controller is the base one: base_controller)
_REPEATED = {"layout", "density", "seed", "duration_s", "demand_scale", "demand_reading", "controller"}


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings to ``prefix.key`` columns; lists as JSON text."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        elif isinstance(value, list | tuple):
            out[name] = json.dumps(value, sort_keys=True)
        else:
            out[name] = value
    return out


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def provenance_columns(config: Mapping[str, Any]) -> dict[str, Any]:
    """The provenance of a run from its run_config.json (only ``source_revision`` for runs that
    predate the ``provenance`` block)."""
    prov = config.get("provenance") if isinstance(config.get("provenance"), Mapping) else {}
    revision = prov.get("source_revision", config.get("source_revision"))
    out: dict[str, Any] = {
        "commit": prov.get("commit", revision.removesuffix("+dirty") if revision else None),
        "dirty": prov.get("dirty", revision.endswith("+dirty") if revision else None),
        "source_revision": revision,
        "python": prov.get("python"),
    }
    for name, version in dict(prov.get("packages") or {}).items():
        out[f"pkg.{name}"] = version
    for key, value in dict(prov.get("machine") or {}).items():
        out[f"machine.{key}"] = value
    return out


def settings_of(task: RowTask) -> dict[str, Any]:
    return {"layout": task.layout, "density": task.density, "demand_scale": task.demand_scale,
            "demand_reading": task.demand_reading, "controller": task.variant, "seed": task.seed,
            "duration_s": task.duration_s, "row": task.name, "base_controller": task.controller,
            "planner_params": json.dumps(dict(_pairs(task)), sort_keys=True)}


def _pairs(task: RowTask) -> dict[str, Any]:
    from dsip_ros.campaign.spec import planner_param_pairs

    return planner_param_pairs(task.planner_params)


def result_record(task: RowTask) -> dict[str, Any] | None:
    """The tidy row of a finished run (None without a metrics.json)."""
    metrics = _read_json(task.path / "metrics.json")
    if not metrics:
        return None
    record = settings_of(task)
    record.update(provenance_columns(_read_json(task.path / "run_config.json")))
    record.update({k: v for k, v in flatten(metrics).items() if k not in _REPEATED})
    departed, waiting = metrics.get("vehicles_departed"), metrics.get("vehicles_waiting_to_enter")
    if isinstance(departed, int) and isinstance(waiting, int):
        record["vehicles_due"] = departed + waiting
        record["waiting_share"] = waiting / (departed + waiting) if departed + waiting else 0.0
    return record


def timeseries_records(task: RowTask) -> list[dict[str, Any]]:
    """The run's timeseries.csv rows with its settings."""
    path = task.path / "timeseries.csv"
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError:
        return []
    keys = {k: v for k, v in settings_of(task).items() if k in (*SETTING_COLUMNS, "row")}
    out = []
    for r in rows:
        try:
            out.append({**keys, **{k: float(v) for k, v in r.items()}})
        except (TypeError, ValueError):
            continue
    return out


def frame(records: Iterable[Mapping[str, Any]]):
    """A pandas DataFrame of records, settings first, provenance next, then the metrics A-Z."""
    import pandas as pd

    df = pd.DataFrame(list(records))
    if df.empty:
        return df
    first = [c for c in (*SETTING_COLUMNS, *ROW_COLUMNS, *PROVENANCE_COLUMNS) if c in df.columns]
    prov = sorted(c for c in df.columns if c.startswith(("pkg.", "machine.")))
    rest = sorted(c for c in df.columns if c not in first and c not in prov)
    df = df[first + prov + rest]
    return df.sort_values(["layout", "density", "demand_scale", "controller", "seed"], kind="stable",
                          ignore_index=True)


def write_results(records: Iterable[Mapping[str, Any]], out_root: Path,
                  timeseries: Iterable[Mapping[str, Any]] = ()) -> Path:
    """results.parquet, results.csv (and timeseries.parquet when there is a timeseries) under
    ``out_root``; returns the parquet path. Written to a temporary name first."""
    df = frame(records)
    out_root.mkdir(parents=True, exist_ok=True)
    parquet = out_root / RESULTS_PARQUET
    tmp = out_root / (RESULTS_PARQUET + ".tmp")
    df.to_parquet(tmp, index=False)
    tmp.replace(parquet)
    tmp = out_root / (RESULTS_CSV + ".tmp")
    df.to_csv(tmp, index=False)
    tmp.replace(out_root / RESULTS_CSV)
    ts = list(timeseries)
    if ts:
        import pandas as pd

        tmp = out_root / (TIMESERIES_PARQUET + ".tmp")
        pd.DataFrame(ts).to_parquet(tmp, index=False)
        tmp.replace(out_root / TIMESERIES_PARQUET)
    return parquet


def read_results(path: Path):
    """results.parquet or results.csv (or a directory holding one) as a DataFrame."""
    import pandas as pd

    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_PARQUET if (path / RESULTS_PARQUET).exists() else path / RESULTS_CSV
    if path.suffix == ".csv":
        return pd.read_csv(path)
    return pd.read_parquet(path)
