"""The report of ``capillary reproduce``: each figure beside the paper's claim and the number
measured here, with the commands, code version and time that made it (``report.md`` and its
HTML twin, written from the same sections)."""

from __future__ import annotations

import html
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

PAPER = ("Reinforcement Learning Enables Autonomous Microrobot Navigation and Intervention in "
         "Simulated Blood Capillaries")


def _table(path: Path) -> dict[str, np.ndarray]:
    import h5py

    with h5py.File(path / "phase_diagram.h5", "r") as handle:
        return {name: handle[name][...] for name in handle if isinstance(handle[name],
                                                                          h5py.Dataset)}


def _best_point(table: dict[str, np.ndarray]) -> str:
    success = table["success_probability"]
    i, j = np.unravel_index(int(np.nanargmax(success)), success.shape)
    return (f"highest success {success[i, j]:.0%} ({int(table['successes'][i, j])}/"
            f"{int(table['members'][i, j])}) at a = {table['radius_um'][i]:g} µm, "
            f"{table['speed_bl_per_s'][j]:g} bl/s")


def _smallest_row(table: dict[str, np.ndarray]) -> str:
    successes, members = table["successes"][0].sum(), table["members"][0].sum()
    return (f"smallest robots (a = {table['radius_um'][0]:g} µm), all speeds: "
            f"{int(successes)}/{int(members)} succeed")


def measure_system(folders: dict[str, Path]) -> list[str]:
    """The deployment's lines (for Figure 1 and the movie)."""
    import h5py

    folder = folders["deployment"]
    summary = json.loads((folder / "summary.json").read_text())
    with h5py.File(folder / "deploy.h5", "r") as handle:
        mask = handle["mask"][...] > 0
        peak = float(handle["flow_speed"][...][mask].max())
    lines = [f"peak / mean flow speed {peak:.2f}; sources (µm): "
             + ", ".join(f"({x:g}, {y:g})" for x, y in summary["sources_um"])]
    for name, entry in summary["policies"].items():
        lines.append(f"{name} (a = {entry['radius_um']:g} µm, {entry['speed_bl_per_s']:g} bl/s) "
                     f"over {summary['config']['duration_s']:g} s: "
                     f"{entry['robots_within_20um']:g} robots within 20 µm, equilibrium "
                     f"distance {entry['equilibrium_distance_um']:.1f} µm, success "
                     f"{entry['success']}")
    return lines


def measure_phase_diagram(folders: dict[str, Path]) -> list[str]:
    from taichi_capillary.reproduce.paper_points import comparison_rows

    table = _table(folders["phase_diagram"])
    lines = [_smallest_row(table), _best_point(table),
             f"{int(table['successes'].sum())}/{int(table['members'].sum())} trained members "
             "succeed over the grid"]
    for row in comparison_rows(table):
        low, high = row["ci"]
        lines.append(f"at ({row['radius_um']:g} µm, {row['speed_bl_per_s']:g} bl/s): paper "
                     f"{row['paper_claim']}; ours {row['successes']}/{row['members']} reached "
                     f"(95 % CI {low:.0%}-{high:.0%}), sustained {row['sustained']:.0%}, "
                     f"run-and-rotate {row['run_and_rotate_success']:.0%}")
    return lines


def measure_transfer(folders: dict[str, Path]) -> list[str]:
    table = _table(folders["transfer"])
    info = json.loads((folders["transfer"] / "transfer.json").read_text())
    trained = info.get("trained_task", {})
    return [f"policy trained at a = {trained.get('radius_um', float('nan')):g} µm, "
            f"{trained.get('speed_bl_per_s', float('nan')):g} bl/s "
            f"({Path(info.get('checkpoint', '')).name})", _smallest_row(table),
            _best_point(table)]


def measure_peclet(folders: dict[str, Path]) -> list[str]:
    table = _table(folders["phase_diagram"])
    lines = []
    for kind, label in (("t", "Pe_t"), ("r", "Pe_r")):
        pe = table[f"pe_{kind}_water"]
        for name, where in ((f"{label} < 1", pe < 1), (f"{label} ≥ 1", pe >= 1)):
            members = int(table["members"][where].sum())
            lines.append(f"{name} (water): {int(table['successes'][where].sum())}/{members} "
                         "members succeed" if members else f"{name} (water): no grid points")
    return lines


def measure_strategies(folders: dict[str, Path]) -> list[str]:
    summary = json.loads((folders["strategies"] / "summary.json").read_text())
    k = int(summary["k"])
    silhouette = summary.get("silhouette_curve", {}).get(str(k), float("nan"))
    clusters = sorted(summary["clusters"], key=lambda c: -c["size"])
    largest = "; ".join(f"cluster {c['cluster']}: {c['phenotype']} ({c['size']} policies, "
                        f"success {c['successes']}/{c['deployed']})" for c in clusters[:3])
    stability = summary.get("stability", {}).get("ari_mean", float("nan"))
    return [f"{summary['policies']} policies, k = {k} (silhouette {silhouette:.2f}, bootstrap "
            f"ARI {stability:.2f})", f"largest clusters: {largest}",
            f"the run-and-rotate heuristic falls in cluster "
            f"{summary.get('run_and_rotate', {}).get('nearest_cluster')}"]


def _scalars(data: Any, prefix: str = "", depth: int = 0) -> list[str]:
    """``key path = value`` for the numbers and flags of a nested mapping."""
    if isinstance(data, dict) and depth < 3:
        return [line for key, value in data.items()
                for line in _scalars(value, f"{prefix}{key} ", depth + 1)]
    if isinstance(data, bool):
        return [f"{prefix.strip()} = {data}"]
    if isinstance(data, int | float):
        return [f"{prefix.strip()} = {data:.3g}"]
    return []


def measure_applications(folders: dict[str, Path]) -> list[str]:
    lines = []
    path = folders["blocking"] / "blocking.json"
    if path.exists():
        data = json.loads(path.read_text())
        rows = sorted(data.get("table", []), key=lambda r: (r["radius_um"], r["robots"]))
        lines.append("blocking, leak over the free flow: " + "; ".join(
            f"{r['robots']} robots of a = {r['radius_um']:g} µm: {r['total']:.2f}"
            for r in rows))
        below = data.get("robots_for_leak_below_5_percent")
        if below:
            lines.append("robots needed for a leak below 5 %: " + "; ".join(
                f"a = {radius} µm: {count}" for radius, count in below.items()))
    else:
        lines.append(f"blocking: {path} not found")
    path = folders["unblocking"] / "unblocking.json"
    if path.exists():
        acceptance = json.loads(path.read_text()).get("acceptance", {})
        lines.append("unblocking, restored over free leak: " + "; ".join(
            f"{name}: {entry['restored_over_free']:.2f}" for name, entry in acceptance.items()))
    else:
        lines.append(f"unblocking: {path} not found (not run or failed)")
    return lines


FIGURE_STAGES: dict[str, tuple[str, ...]] = {
    "fig1_system.png": ("deployment",),
    "fig2_phase_diagram.png": ("phase_diagram",),
    "fig2_transfer.png": ("transfer", "phase_diagram"),
    "fig2_peclet.png": ("phase_diagram",),
    "fig3_strategies.png": ("strategies",),
    "fig4_applications.png": ("blocking",),  # and the unblocking panels when it ran
    "movie.gif": ("deployment",),
}
"""Figure or movie -> the stages whose outputs it reads (the runner draws it once they exist;
the report measures its section from them)."""

SECTIONS: list[tuple[str, str, str, Callable[[dict[str, Path]], list[str]]]] = [
    ("fig1_system.png", "Figure 1: the simulated system",
     "Fig. 1: capillary geometry with its lattice-Boltzmann flow; the static concentration field "
     "of a source at (119, 175) µm, constrained by the capillary walls.", measure_system),
    ("fig2_phase_diagram.png", "Figure 2: phase diagram",
     "A forbidden regime for small, slow colloids; the highest success probability (80 %) at "
     "r = 1.4 µm and 2.5 body lengths/s (success: ≥ 8 of 10 robots within 20 µm in a two-hour "
     "deployment).", measure_phase_diagram),
    ("fig2_transfer.png", "Appendix: model transfer",
     "A single successfully trained policy deployed across the grid keeps the forbidden region: "
     "a physical boundary, not an algorithmic one.", measure_transfer),
    ("fig2_peclet.png", "Appendix: Péclet analysis",
     "The translational Péclet boundary does not precisely match the success data: the flow "
     "prevents a pure diffusion description.", measure_peclet),
    ("fig3_strategies.png", "Figure 3: strategies",
     "Multiple universal strategy types; the two dominant clusters are Run-and-Rotate "
     "(clockwise and counter-clockwise), independent of robot size and speed.", measure_strategies),
    ("fig4_applications.png", "Figure 4: blocking and unblocking",
     "Blocking efficiency grows with robot size and number; after unblocking the leak rates "
     "overlap with the free-flow baseline.", measure_applications),
    ("movie.gif", "Movie: a deployment",
     "(not in the paper) robots and RBCs of one deployment over the flow-speed map.",
     measure_system),
]
"""(figure file, title, the paper's claim, measurement); the stages are ``FIGURE_STAGES``."""


def claims(record: dict[str, Any], folders: dict[str, Path]) -> list[dict[str, Any]]:
    """The report's sections: figure, claim, measured numbers and the steps behind them."""
    steps = record["steps"]
    sections = []
    for figure, title, claim, measure in SECTIONS:
        stages = FIGURE_STAGES[figure]
        ready = all(steps.get(s, {}).get("status") in ("done", "reused", "complete")
                    for s in stages)
        if ready:
            try:
                measured = measure(folders)
            except (OSError, KeyError, ValueError, TypeError) as error:
                measured = [f"could not be read: {type(error).__name__}: {error}"]
        else:
            measured = ["not measured: " + "; ".join(
                f"{s} {steps.get(s, {}).get('status', 'not run')}"
                + (f" ({steps[s]['message']})" if steps.get(s, {}).get("message") else "")
                for s in stages)]
        sections.append({"figure": figure, "title": title, "claim": claim,
                         "measured": measured, "drawn": steps.get(figure, {}).get("status")
                         in ("done", "complete"), "steps": [steps[s] for s in (*stages, figure)
                                              if s in steps]})
    return sections


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    return f"{seconds / 60:.1f} min" if seconds >= 90 else f"{seconds:.1f} s"


def render_markdown(record: dict[str, Any], sections: list[dict[str, Any]]) -> str:
    lines = [f"# Reproduction report ({record['preset']} preset)", "",
             f"Paper: *{PAPER}*. Code version `{record['code_version']}`. Configuration: "
             f"`{json.dumps(record['config'])}`.", ""]
    for section in sections:
        lines += [f"## {section['title']}", ""]
        if section["drawn"]:
            lines += [f"![{section['title']}](figures/{section['figure']})", ""]
        else:
            lines += [f"*{section['figure']} was not drawn.*", ""]
        lines += [f"**Paper:** {section['claim']}", "", "**Measured here:**", ""]
        lines += [f"- {line}" for line in section["measured"]] + [""]
        lines += ["| step | status | time | code version | command |", "| --- | --- | --- | --- "
                  "| --- |"]
        for step in section["steps"]:
            command = f"`{step['command']}`" if step["command"] else "—"
            status = step["status"] + (f": {step['message']}" if step["message"] else "")
            lines.append(f"| {step['name']} | {status.replace('|', '/')} | "
                         f"{_duration(step['seconds'])} | {step['code_version'] or '—'} | "
                         f"{command.replace('|', '/')} |")
        lines.append("")
    return "\n".join(lines)


def render_html(record: dict[str, Any], sections: list[dict[str, Any]]) -> str:
    e = html.escape
    parts = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
             f"<title>Reproduction report ({e(record['preset'])})</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
             "img{max-width:100%}table{border-collapse:collapse;font-size:small}"
             "td,th{border:1px solid #999;padding:3px 6px;vertical-align:top}"
             "code{font-size:small}</style></head><body>",
             f"<h1>Reproduction report ({e(record['preset'])} preset)</h1>",
             f"<p>Paper: <em>{e(PAPER)}</em>. Code version <code>{e(record['code_version'])}"
             f"</code>. Configuration: <code>{e(json.dumps(record['config']))}</code>.</p>"]
    for section in sections:
        parts.append(f"<h2>{e(section['title'])}</h2>")
        if section["drawn"]:
            parts.append(f"<img src=\"figures/{e(section['figure'])}\" "
                         f"alt=\"{e(section['title'])}\">")
        else:
            parts.append(f"<p><em>{e(section['figure'])} was not drawn.</em></p>")
        parts.append(f"<p><strong>Paper:</strong> {e(section['claim'])}</p>")
        parts.append("<p><strong>Measured here:</strong></p><ul>"
                     + "".join(f"<li>{e(line)}</li>" for line in section["measured"])
                     + "</ul>")
        rows = "".join(
            f"<tr><td>{e(s['name'])}</td><td>{e(s['status'])}"
            f"{': ' + e(s['message']) if s['message'] else ''}</td>"
            f"<td>{e(_duration(s['seconds']))}</td><td>{e(s['code_version'] or '—')}</td>"
            f"<td><code>{e(s['command'] or '—')}</code></td></tr>" for s in section["steps"])
        parts.append("<table><tr><th>step</th><th>status</th><th>time</th>"
                     f"<th>code version</th><th>command</th></tr>{rows}</table>")
    parts.append("</body></html>")
    return "\n".join(parts)
