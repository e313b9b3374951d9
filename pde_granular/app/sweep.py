"""Parameter sweeps: independent runs of one scene over a grid of parameter values.

Each run goes through :func:`pde_granular.app.pipeline.run_scene` into its own
directory and is recorded in ``sweep.json``; a sweep run again skips the runs
already complete. Runs go serially or to Dask workers (:func:`~.client.get_client`).
"""

from __future__ import annotations

import itertools
import json
import os
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..io.checkpoint import write_json_atomic
from .client import get_client, import_distributed

__all__ = ["SWEEP_FILE", "SweepRun", "sweep"]

SWEEP_FILE = "sweep.json"


@dataclass
class SweepRun:
    """One run of a sweep: its overrides, directory, status and error text."""

    index: int
    overrides: dict[str, Any]
    output: Path
    status: str
    error: str | None = None
    results: Path | None = None


def _run_one(scene_path: str | None, overrides: dict[str, Any], output: str,
             run: Callable | None) -> dict[str, Any]:
    """One sweep member; returns a JSON-ready status instead of raising."""
    try:
        if run is not None:
            result = run(scene_path, overrides, output)
        else:
            from .pipeline import run_scene
            from .scenes import load_scene

            # the sweep's own folder: a member that failed before is run again from scratch
            result = run_scene(load_scene(scene_path, **overrides), output, progress=False,
                               overwrite=True).results
        return {"status": "complete", "results": os.fspath(result) if result is not None else None}
    except Exception as err:  # noqa: BLE001 - one failed member must not stop the sweep
        return {"status": "failed", "error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc(limit=5)}


def _grid(parameters: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    if not isinstance(parameters, Mapping) or not parameters:
        raise ValueError(
            "`parameters` must map scene keys like 'injection__p_in' to lists of values, "
            f"got {parameters!r}"
        )
    names, values = [], []
    for key, vals in parameters.items():
        if "__" not in key:
            raise ValueError(f"sweep parameter {key!r} must be written 'table__key' (e.g. 'injection__p_in')")
        if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or len(vals) == 0:
            raise ValueError(f"sweep parameter {key!r} needs a non-empty list of values, got {vals!r}")
        names.append(key)
        values.append(list(vals))
    return [dict(zip(names, combo)) for combo in itertools.product(*values)]


def sweep(
    scene_path: str | os.PathLike | None,
    parameters: Mapping[str, Sequence[Any]],
    output: str | os.PathLike,
    *,
    scheduler: Any = None,
    n_workers: int | None = None,
    run: Callable[[str | None, dict[str, Any], str], Any] | None = None,
) -> list[SweepRun]:
    """Run a scene once per combination of parameter values.

    Parameters
    ----------
    scene_path : path or None
        Scene file (``None``: the embedded default).
    parameters : mapping
        ``"table__key" -> list of values``, e.g. ``{"injection__p_in": [50e3, 1e5]}``;
        the runs cover their Cartesian product.
    output : path
        Sweep directory: ``run_000``, ``run_001``, ... and ``sweep.json``.
    scheduler, n_workers
        See :func:`get_client`.
    run : callable, optional
        ``run(scene_path, overrides, output_dir)`` replacing the default
        ``run_scene(load_scene(scene_path, **overrides), output_dir)``; it must be
        picklable to reach Dask workers.

    Returns
    -------
    list of SweepRun
        In grid order. A failed member is recorded (``status="failed"``, ``error``)
        and the others still run; a second call skips members already complete.
    """
    grid = _grid(parameters)
    scene_str = None if scene_path is None else os.fspath(scene_path)
    if run is None:
        # every scene is validated before any work starts
        from .scenes import load_scene

        for overrides in grid:
            load_scene(scene_str, **overrides)
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    record_path = output / SWEEP_FILE
    old = {}
    if record_path.is_file():
        previous = json.loads(record_path.read_text())
        if previous.get("scene") != scene_str or previous.get("parameters") != json.loads(json.dumps(dict(parameters))):
            raise ValueError(
                f"{output} holds a sweep of other parameters; choose another output directory"
            )
        old = {r["index"]: r for r in previous.get("runs", [])}
    runs = [
        SweepRun(i, overrides, output / f"run_{i:03d}",
                 old.get(i, {}).get("status", "pending"), old.get(i, {}).get("error"),
                 Path(old[i]["results"]) if old.get(i, {}).get("results") else None)
        for i, overrides in enumerate(grid)
    ]

    def save() -> None:
        write_json_atomic(record_path, {
            "scene": scene_str,
            "parameters": dict(parameters),
            "runs": [{"index": r.index, "overrides": r.overrides, "output": r.output.name,
                      "status": r.status, "error": r.error,
                      "results": os.fspath(r.results) if r.results else None} for r in runs],
        })

    def record(r: SweepRun, outcome: dict[str, Any]) -> None:
        r.status = outcome["status"]
        r.error = outcome.get("error")
        r.results = Path(outcome["results"]) if outcome.get("results") else None
        save()

    todo = [r for r in runs if r.status != "complete"]
    save()
    with get_client(scheduler, n_workers) as client:
        if client is None:
            for r in todo:
                record(r, _run_one(scene_str, r.overrides, os.fspath(r.output), run))
        else:
            distributed = import_distributed()
            futures = {client.submit(_run_one, scene_str, r.overrides, os.fspath(r.output), run,
                                     pure=False): r for r in todo}
            for fut in distributed.as_completed(futures):
                record(futures[fut], fut.result())
    return runs
