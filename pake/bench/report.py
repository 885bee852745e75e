"""Benchmark output: a rich table for people, exactly one JSON object on stdout with --json."""

from __future__ import annotations

import json
import os
import platform

from rich.console import Console
from rich.markup import escape
from rich.table import Table


def machine_info() -> dict:
    import torch

    info = {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }
    try:
        with open("/proc/cpuinfo") as f:
            info["cpu_model"] = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        pass
    return info


def result(name: str, metrics: dict, ratios: dict, targets: dict | None = None, limits: dict | None = None) -> dict:
    """``targets``: floors a measure should reach (throughputs); ``limits``: ceilings it should
    stay under (latencies)."""
    out = {"bench": name, "metrics": metrics, "ratios": ratios, "machine": machine_info()}
    if targets:
        out["targets"] = targets
    if limits:
        out["limits"] = limits
    return out


def emit(res: dict, as_json: bool, out: Console, err: Console) -> None:
    if as_json:
        print(json.dumps(res))
        return
    targets, limits = res.get("targets", {}), res.get("limits", {})
    table = Table(
        title=f"pake bench {res['bench']}  ({res['machine']['cpus']} CPUs, {res['machine'].get('cpu_model', '')})"
    )
    for col in ("measure", "value", "target", "met"):
        table.add_column(col, justify="right" if col != "measure" else "left")
    for group in ("metrics", "ratios"):
        for k, v in res[group].items():
            t, lim = targets.get(k), limits.get(k)
            if t is not None:
                goal, ok = f"≥ {t:,}", v >= t
            elif lim is not None:
                goal, ok = f"≤ {lim:,}", v <= lim
            else:
                goal, ok = "", None
            met = "" if ok is None else ("[green]yes[/]" if ok else "[red]no[/]")
            table.add_row(escape(k), _fmt(v), goal, met)
    out.print(table)


def _fmt(v: float | int | str) -> str:
    if isinstance(v, str):
        return escape(v)
    if isinstance(v, float) and 0 < abs(v) < 0.01:
        return f"{v:.3g}"
    return f"{v:,.3f}" if isinstance(v, float) and abs(v) < 100 else f"{v:,.0f}"
