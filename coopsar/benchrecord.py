"""``coopsar bench all`` and ``coopsar bench compare``: one summary of the short benchmarks, and a diff.

Why: the server's link latency and the map merge time both slipped without anyone noticing
(issue 27). ``bench all`` runs each benchmark that takes a minute or so as its own
``coopsar ... --json`` process (a crash or a hang in one does not lose the others), keeps
its headline figures and writes one JSON summary with the machine's CPU count and load
average, because on a shared machine a figure means little without the load it ran under.
``bench compare A B`` flags every figure of B more than 25 % worse than A's as a ratio. It
is a command, not a test: machines are noisy, and a person reads the flags with the loads.

The summary (``SCHEMA_VERSION``)::

    {"benchmark": "all", "schema": 1, "quick": bool, "started": ISO-8601 UTC, "commit": str|null,
     "machine": {"cpu_count": int, "load_start": [1, 5, 15 min], "load_end": [...], "python": str},
     "wall_s": float,
     "benches": {NAME: {"ok": bool, "wall_s": float, "command": [...], "error": str|null,
                        "exit_code": int, "note": str (a target missed),
                        "figures": {FIGURE: {"value": float, "better": "lower"|"higher"}}}}}
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1
WORSE_RATIO = 1.25
"""A figure this much worse than the baseline's, as a ratio, is flagged."""

Figures = dict[str, dict[str, Any]]


def _fig(value: Any, better: str) -> dict[str, Any] | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return {"value": float(value), "better": better}


def _pick(out: Figures, name: str, value: Any, better: str) -> None:
    f = _fig(value, better)
    if f is not None:
        out[name] = f


def _dig(data: Any, *path: str | int) -> Any:
    for p in path:
        in_dict = isinstance(data, dict) and p in data
        in_list = isinstance(data, list) and isinstance(p, int) and -len(data) <= p < len(data)
        if not (in_dict or in_list):
            return None
        data = data[p]  # type: ignore[index]
    return data


def _lower(key: str) -> bool:
    k = key.lower()
    if k.startswith("target"):
        return False  # a benchmark's target is a constant, not a figure
    ends = ("_ms", "_s", "_seconds", "_m", "_cm", "_deg", "_frames")
    has = ("err", "rmse", "latency", "cost", "ratio_to_reference", "cpu_ms", "us_per_sample")
    return k.endswith(ends) or k.startswith(("p50", "p95", "p99")) or any(h in k for h in has)


def _higher(key: str) -> bool:
    k = key.lower()
    return k.endswith(("per_s", "steps_s", "per_cpu_s")) or "throughput" in k or "speedup" in k


def generic_figures(data: Any, prefix: str = "", limit: int = 40) -> Figures:
    """Numeric leaves whose name says which way is better (``*_ms``, ``*_s``, ``*err*``,
    ``latency``: lower; ``*per_s*``, ``*steps_s``, ``*speedup*``: higher), as ``a.b.c`` paths;
    the first ``limit``.

    Used for benchmarks without a hand-written extractor; names that say neither are left out
    (a count is not better or worse).
    """
    out: Figures = {}

    def walk(d: Any, path: str) -> None:
        if len(out) >= limit:
            return
        if isinstance(d, dict):
            for k, v in d.items():
                walk(v, f"{path}.{k}" if path else str(k))
        elif isinstance(d, list) and len(d) <= 12:
            for i, v in enumerate(d):
                walk(v, f"{path}.{i}")
        else:
            leaf = path.rsplit(".", 1)[-1]
            if _higher(leaf):
                _pick(out, path, d, "higher")
            elif _lower(leaf):
                _pick(out, path, d, "lower")

    walk(data, prefix)
    return out


def server_figures(data: dict[str, Any]) -> Figures:
    """p50/p99 per fleet size, the held ratio and the dashboards' frame rate."""
    out: Figures = {}
    for r in data.get("runs", []):
        n = r.get("uavs")
        tag = f"d{r['dashboards']}_" if r.get("dashboards") else ""
        _pick(out, f"{tag}p50_ms_at_{n}", r.get("p50_ms"), "lower")
        _pick(out, f"{tag}p99_ms_at_{n}", r.get("p99_ms"), "lower")
        _pick(out, f"{tag}held_ratio_at_{n}", r.get("held_ratio"), "higher")
        _pick(out, f"{tag}srv_request_mean_ms_at_{n}", _dig(r, "server_handling_ms", "task_request", "mean"), "lower")
    return out


def map_figures(data: dict[str, Any]) -> Figures:
    """Wall and CPU time and the accuracy of ``bench map``, plus wrong merges accepted."""
    out: Figures = {}
    s = data.get("summary", data)
    for k, v in s.items():
        if isinstance(v, int | float) and not isinstance(v, bool):
            if "accepted" in k and "wrong" not in k:
                _pick(out, k, v, "higher")
            elif _lower(k) or "wrong" in k or "deg" in k or "_m" in k or "cm" in k:
                _pick(out, k, v, "lower")
    return out


@dataclass(frozen=True)
class Bench:
    """One benchmark of the record: its command (full and quick) and how its figures are read."""

    name: str
    full: tuple[str, ...]
    quick: tuple[str, ...]
    figures: Callable[[Any], Figures] = generic_figures
    timeout_s: float = 600.0


BENCHES: tuple[Bench, ...] = (
    Bench("sim", ("bench", "sim"), ("bench", "sim", "--envs", "16", "--steps", "100", "--async-steps", "50")),
    Bench("policy", ("bench", "policy"), ("bench", "policy", "--repeats", "200")),
    Bench("map", ("bench", "map"), ("bench", "map", "--seeds", "3", "--hall-seeds", "1"), map_figures),
    Bench("server", ("bench", "server"), ("bench", "server", "--duration", "5"), server_figures),
    Bench(
        "server_dashboards",
        ("bench", "server", "--uavs", "20", "--dashboards", "3"),
        ("bench", "server", "--uavs", "20", "--dashboards", "3", "--duration", "5"),
        server_figures,
    ),
    Bench(
        "allocation",
        ("bench", "allocation", "--groups", "2x10,3x20", "--no-scenarios"),
        ("bench", "allocation", "--groups", "2x10", "--limit", "5", "--no-scenarios", "--methods", "greedy,auction"),
    ),
    Bench("altitude", ("eval", "altitude", "--flights", "8"), ("eval", "altitude", "--flights", "2")),
)


def run_one(bench: Bench, quick: bool, python: str = sys.executable, env: dict[str, str] | None = None) -> dict:
    """Run one benchmark as ``python -m coopsar ... --json``; its entry of the summary."""
    cmd = [python, "-m", "coopsar", *(bench.quick if quick else bench.full), "--json"]
    t0 = time.perf_counter()
    entry: dict[str, Any] = {"ok": False, "command": cmd[2:], "error": None, "figures": {}}
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=bench.timeout_s, env=env or os.environ.copy(), check=False
        )
    except subprocess.TimeoutExpired:
        entry["error"] = f"timed out after {bench.timeout_s:.0f} s"
        entry["wall_s"] = round(time.perf_counter() - t0, 2)
        return entry
    entry["wall_s"] = round(time.perf_counter() - t0, 2)
    entry["exit_code"] = proc.returncode
    try:
        data = parse_json_output(proc.stdout)
    except ValueError as exc:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        entry["error"] = f"exit {proc.returncode}: " + " | ".join(tail) if proc.returncode else str(exc)
        return entry
    # A benchmark that printed its JSON ran: a non-zero exit then means a missed target
    # (``bench map`` exits 1 so), which the figures show; it is recorded, not an error.
    entry["figures"] = bench.figures(data)
    entry["ok"] = True
    if proc.returncode:
        entry["note"] = f"exit {proc.returncode} after printing its figures (a target missed)"
    return entry


def parse_json_output(text: str) -> Any:
    """The JSON a ``--json`` benchmark printed (the whole output, or its last line that parses).

    Raises:
        ValueError: nothing in the output is JSON.
    """
    text = text.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    for line in reversed(text.splitlines()):
        try:
            return json.loads(line)
        except json.JSONDecodeError:
            continue
    raise ValueError(f"no JSON in the benchmark's output (first 200 chars: {text[:200]!r})")


def _commit() -> str | None:
    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
        return out.stdout.strip() or None
    except OSError:
        return None


def run_all(
    quick: bool, only: Iterable[str] | None = None, benches: tuple[Bench, ...] = BENCHES, log: Any = None
) -> dict[str, Any]:
    """Run the benchmarks (``only``: a subset by name) and return the summary (module docstring).

    Raises:
        ValueError: ``only`` names a benchmark that does not exist.
    """
    names = [b.name for b in benches]
    chosen = list(only) if only else names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {', '.join(unknown)}; known: {', '.join(names)}")
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    load0 = [round(x, 2) for x in os.getloadavg()]
    t0 = time.perf_counter()
    out: dict[str, Any] = {}
    for b in benches:
        if b.name not in chosen:
            continue
        if log:
            log(f"bench all: {b.name} ({'quick' if quick else 'full'})")
        out[b.name] = run_one(b, quick)
        if log:
            e = out[b.name]
            log(f"  {b.name}: {'ok' if e['ok'] else 'FAILED ' + str(e['error'])} in {e['wall_s']} s")
    return {
        "benchmark": "all",
        "schema": SCHEMA_VERSION,
        "quick": quick,
        "started": started,
        "commit": _commit(),
        "machine": {
            "cpu_count": os.cpu_count(),
            "load_start": load0,
            "load_end": [round(x, 2) for x in os.getloadavg()],
            "python": platform.python_version(),
        },
        "wall_s": round(time.perf_counter() - t0, 2),
        "benches": out,
    }


@dataclass(frozen=True)
class Change:
    """One figure in both summaries."""

    bench: str
    figure: str
    before: float
    after: float
    better: str

    @property
    def worse_ratio(self) -> float:
        """How many times worse ``after`` is (below 1: better). Zero baselines compare by difference."""
        a, b = self.before, self.after
        if self.better == "lower":
            if a <= 0:
                return math.inf if b > a else 1.0
            return b / a
        if b <= 0:
            return math.inf if a > b else 1.0
        return a / b

    def flagged(self, ratio: float = WORSE_RATIO) -> bool:
        return self.worse_ratio > ratio


def load_summary(path: Path) -> dict[str, Any]:
    """A ``bench all --json`` summary from a file.

    Raises:
        ValueError: the file is not JSON or not such a summary (with what was wrong).
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read a JSON summary ({exc})") from None
    if not isinstance(data, dict) or data.get("benchmark") != "all" or not isinstance(data.get("benches"), dict):
        raise ValueError(f"{path}: not a `coopsar bench all --json` summary (no benchmark 'all' with benches)")
    return data


def compare(a: dict[str, Any], b: dict[str, Any]) -> tuple[list[Change], list[str]]:
    """Every figure present in both summaries, and the notes (figures or benches in one only)."""
    changes: list[Change] = []
    notes: list[str] = []
    for name, ea in a["benches"].items():
        eb = b["benches"].get(name)
        if eb is None:
            notes.append(f"{name}: only in the first summary")
            continue
        if not eb.get("ok"):
            notes.append(f"{name}: failed in the second summary ({eb.get('error')})")
        fa, fb = ea.get("figures", {}), eb.get("figures", {})
        for fig, va in fa.items():
            vb = fb.get(fig)
            if vb is None:
                notes.append(f"{name}.{fig}: only in the first summary")
                continue
            # The newer summary's direction wins: its extractor is the one that knows better.
            better = vb.get("better") or va.get("better", "lower")
            changes.append(Change(name, fig, float(va["value"]), float(vb["value"]), better))
    for name in b["benches"]:
        if name not in a["benches"]:
            notes.append(f"{name}: only in the second summary")
    return changes, notes


def format_compare(a: dict[str, Any], b: dict[str, Any], ratio: float = WORSE_RATIO) -> tuple[str, int]:
    """The comparison as text and the number of flagged figures."""
    changes, notes = compare(a, b)
    lines = []
    for tag, s in (("A", a), ("B", b)):
        m = s.get("machine", {})
        lines.append(
            f"{tag}: {s.get('started')} commit {s.get('commit')} quick={s.get('quick')} "
            f"cpus={m.get('cpu_count')} load {m.get('load_start')} -> {m.get('load_end')}"
        )
    flagged = 0
    lines.append(f"{'figure':<44} {'A':>12} {'B':>12} {'worse x':>8}")
    for c in changes:
        mark = c.flagged(ratio)
        flagged += mark
        r = c.worse_ratio
        lines.append(
            f"{c.bench + '.' + c.figure:<44} {c.before:>12.4g} {c.after:>12.4g} {r:>8.2f}"
            + (f"  WORSE (> {ratio:.2f}x)" if mark else "")
        )
    lines += [f"note: {n}" for n in notes]
    lines.append(f"{flagged} figure(s) more than {100 * (ratio - 1):.0f}% worse")
    return "\n".join(lines), flagged
