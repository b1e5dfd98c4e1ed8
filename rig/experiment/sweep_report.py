"""A finished sweep's outputs: per cell the paired summary of `earl reproduce`, and the grid at a glance.

DIR/cells/<cell>/summary.md and summary.json: the cell's rows (its arm's and its baseline's) analysed
exactly as `earl reproduce --arms ARM --blocks B` analyses its own (`reproduce.analyse_rows`, pooled over
the blocks with the block rule). DIR/summary.md and summary.json: one line per cell with its primary
window (finding 1's "during" for an arm without a learned model, finding 3's "after" for one with it).
DIR/grid.png: those ratios as a heat map, magnitude m across, the other coordinates down, each cell
labelled with its ratio and verdict.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from rig.experiment.sweep_config import Cell, Sweep, base_group
from rig.experiment.sweep_run import chunk_file, sweep_protocol

PRIMARY = {False: "during", True: "after"}  # the window a cell's heat-map square shows
SHORT = {"holds": "holds", "reversed": "reversed", "does not hold": "n.s.", "not testable": "n/t"}


def cell_protocol(sweep: Sweep, cell: Cell):
    """The Protocol of `earl reproduce --arms ARM` for this cell (baseline and arm, its variant and population)."""
    base = sweep.settings()[sweep.baseline()]
    return sweep_protocol(sweep, [base, sweep.cell_setting(cell)], cell.variant, cell.population)


def cell_rows(out: Path, sweep: Sweep, cell: Cell, chunks: list | None = None):
    """The cell's trial rows (its baseline's and its arm's) as one Arrow table, in run and trial order.
    `chunks`: the sweep's, when the caller has them already."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    partitions = {cell.id, base_group(cell.variant, cell.population)}
    tables = [pq.read_table(chunk_file(out, c)) for c in (chunks or sweep.chunks()) if c.partition in partitions]
    table = pa.concat_tables(tables)
    return table.sort_by([("setting", "ascending"), ("run", "ascending"), ("trial", "ascending")])


def cell_summary(sweep: Sweep, cell: Cell, table) -> tuple[dict, dict]:
    """(the cell's summary as `earl reproduce` builds it, its line of the grid summary) from its rows.
    No files: it runs as a Ray task wherever there is a free core."""
    from rig.experiment.report import build_summary
    from rig.experiment.reproduce import analyse_rows, block_summaries

    p = cell_protocol(sweep, cell)
    base_name, setting = sweep.baseline(), sweep.cell_setting(cell)
    settings = {base_name: sweep.settings()[base_name], setting.name: setting}
    columns = {name: table.column(name).to_pylist() for name in ("setting", "run", "trial", "steps", "capped")}
    _, arms, blocks = analyse_rows(columns, settings, base_name, p)
    meta = {
        "variant": p.variant,
        "variant_switches": p.variant_switches,
        "seed": p.seed,
        "runs": p.runs,
        "social_runs": p.social_runs,
        "trials": p.trials,
        "recorded_trials": p.recorded_trials,
        "cap": p.cap,
        "maze": p.maze,
        "settings_file": p.settings_file,
        "device": "cpu",
        "engine": "cpu",
        "baseline": base_name,
        "population": None if cell.population == "observer" else cell.population,
        "command": f"earl sweep (cell {cell.id})",
        "cell": cell_coordinates(cell),
        **({"blocks": block_summaries(blocks, p)} if p.blocks > 1 else {}),
    }
    capped = {}
    for name in settings:
        chosen = [c for s, c in zip(columns["setting"], columns["capped"]) if s == name]
        capped[name] = {"capped": int(sum(chosen)), "trials": len(chosen)}
    summary = build_summary(arms, meta, capped)
    window = PRIMARY[setting.learns_social_model]
    primary = summary["arms"][setting.name]["windows"].get(window)
    line = {
        "cell": cell.id,
        **cell_coordinates(cell),
        "window": window,
        "finding": None,
        "ratio": None,
        "ci_low": None,
        "ci_high": None,
        "p_holm": None,
        "pairs": 0,
        "verdict": "not testable",
        "block_ratios": [],
    }
    if primary is not None:
        line.update({k: primary[k] for k in ("finding", "ratio", "ci_low", "ci_high", "p_holm", "pairs", "verdict")})
        line["block_ratios"] = [
            b["arms"][setting.name][window]["ratio"]
            for b in summary.get("blocks", [])
            if b["arms"][setting.name].get(window) is not None
        ]
    return summary, line


def analyse_cells(out: Path, sweep: Sweep, *, progress: bool = True) -> list[dict]:
    """Every cell's summary into DIR/cells/<cell>/, computed as Ray tasks when Ray is up (the driver
    reads the rows and writes the files: workers need no shared file system), else here."""
    import ray
    from tqdm import tqdm
    from rig.experiment.report import write_summary

    cells, chunks = sweep.cells(), sweep.chunks()
    bar = tqdm(total=len(cells), unit="cell", desc="analyse", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    lines: dict[str, dict] = {}

    def keep(cell: Cell, summary: dict, line: dict) -> None:
        directory = out / "cells" / cell.id
        directory.mkdir(parents=True, exist_ok=True)
        write_summary(directory, summary)
        lines[cell.id] = line
        bar.update(1)

    try:
        if not ray.is_initialized():
            for cell in cells:
                keep(cell, *cell_summary(sweep, cell, cell_rows(out, sweep, cell, chunks)))
        else:
            task = ray.remote(cell_summary).options(num_cpus=1, max_retries=2)
            sweep_ref = ray.put(sweep)
            limit = 2 * max(int(ray.cluster_resources().get("CPU", 1)), 1)
            queue = list(reversed(cells))
            inflight: dict = {}
            while queue or inflight:
                while queue and len(inflight) < limit:
                    cell = queue.pop()
                    inflight[task.remote(sweep_ref, cell, cell_rows(out, sweep, cell, chunks))] = cell
                ready, _ = ray.wait(list(inflight), num_returns=1)
                for ref in ready:
                    keep(inflight.pop(ref), *ray.get(ref))
    finally:
        bar.close()
    return [lines[c.id] for c in cells]


def cell_coordinates(cell: Cell) -> dict:
    return {
        "arm": cell.arm,
        "magnitude": cell.magnitude,
        "bias_gain": cell.bias_gain,
        "credit_window": cell.credit_window,
        "variant": cell.variant,
        "population": cell.population,
    }


def write_report(out: Path, sweep: Sweep, *, progress: bool = True, timing: dict | None = None) -> list[dict]:
    """Every cell's summary, then DIR/summary.{md,json} and DIR/grid.png; returns the grid's lines."""
    from rig.files import atomic_write

    lines = analyse_cells(out, sweep, progress=progress)
    data = {
        "schema": 1,
        "tool": "earl sweep",
        "observer": "scripted (not human data)",
        "seed": sweep.seed,
        "blocks": sweep.blocks,
        "runs": sweep.runs,
        "social_runs": sweep.social_runs,
        "trials": sweep.trials,
        "recorded_trials": sweep.recorded_trials,
        "cap": sweep.cap,
        "maze": sweep.maze,
        "timing": timing or {},
        "cells": lines,
    }
    atomic_write(out / "summary.json", json.dumps(_finite(data), indent=1, allow_nan=False) + "\n")
    atomic_write(out / "summary.md", render_grid(data))
    plot_grid(
        out / "grid.png",
        lines,
        f"earl sweep: {len(lines)} cells, {sweep.blocks} seed block(s) of "
        f"{sweep.social_runs} pairs, trials 1-{sweep.recorded_trials}; scripted observer (not human data)",
    )
    return lines


def render_grid(data: dict) -> str:
    t = data.get("timing") or {}
    out = [
        "# Sweep",
        "",
        f"{len(data['cells'])} cells; seed {data['seed']}, {data['blocks']} seed block(s) of "
        f"{data['social_runs']} arm runs / {data['runs']} baseline runs, trials 1-{data['recorded_trials']} of "
        f"{data['trials']}, cap {data['cap']}, maze {data['maze']}. Observer: {data['observer']}.",
        "",
    ]
    if t:
        out += [
            f"Chunks: {t.get('chunks')} ({t.get('ran')} run in the last session, {t.get('wall_seconds', 0):.1f} s "
            f"wall on {t.get('cpus')} CPU(s)).",
            "",
        ]
    out += [
        "Each cell is its own `earl reproduce --arms ARM --blocks B` (its summary: cells/<cell>/summary.md); "
        "the window shown is the one testing the arm's finding (1: during, 3: after). Holm is within a cell, "
        "not across the grid.",
        "",
        "| cell | arm | m | k | credit | variant | population | window | ratio | 95% CI | p Holm | blocks | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in data["cells"]:
        blocks = ", ".join(_r(r) for r in c["block_ratios"]) or "-"
        out.append(
            f"| {c['cell']} | {c['arm']} | {c['magnitude']:g} | {_v(c['bias_gain'])} | {_v(c['credit_window'])} "
            f"| {c['variant']} | {c['population']} | {c['window']} | {_r(c['ratio'])} "
            f"| {_r(c['ci_low'])}-{_r(c['ci_high'])} | {_p(c['p_holm'])} | {blocks} | **{c['verdict']}** |"
        )
    return "\n".join(out) + "\n"


def plot_grid(path: Path, lines: list[dict], title: str) -> None:
    """Heat map of log2(ratio) (blue: fewer steps than the baseline), m across, the rest down."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ms = sorted({c["magnitude"] for c in lines})

    def row_of(c: dict) -> str:  # the coordinates other than m, leaving out parameters that do not act
        acting = "".join(
            f"  {k}={c[key]:g}" for k, key in (("k", "bias_gain"), ("w", "credit_window")) if c[key] is not None
        )
        return f"{c['arm']}{acting}  {c['variant']} / {c['population']}"

    rows = list(dict.fromkeys(row_of(c) for c in lines))
    values = np.full((len(rows), len(ms)), np.nan)
    labels = {}
    for c in lines:
        i, j = rows.index(row_of(c)), ms.index(c["magnitude"])
        ratio = c["ratio"]
        if ratio is not None and math.isfinite(ratio) and ratio > 0:
            values[i, j] = math.log2(ratio)
        labels[i, j] = (
            f"{_r(ratio)}\n{SHORT.get(c['verdict'], 'blocks' if 'block' in c['verdict'] else c['verdict'][:8])}"
        )
    figure = Figure(figsize=(2.2 + 1.1 * len(ms) + 2.5, 1.2 + 0.42 * len(rows)), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    image = ax.imshow(values, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
    for (i, j), text in labels.items():
        ax.text(j, i, text, ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(ms)), [f"m={m:g}" for m in ms])
    ax.set_yticks(range(len(rows)), rows, fontsize=7)
    ax.set_title(title, fontsize=8)
    figure.colorbar(
        image,
        ax=ax,
        label="log2 ratio (arm / baseline steps); n.s.: does not hold, blocks: pooled test holds, a block disagrees",
        shrink=0.8,
    )
    figure.savefig(path, dpi=110)


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def _v(x) -> str:
    return "-" if x is None else f"{x:g}"


def _r(x) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.2f}"


def _p(x) -> str:
    return "n/a" if x is None else f"{x:.3g}"
