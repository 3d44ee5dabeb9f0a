"""A self-contained HTML report of a finished run (what ``mhvcsp demo`` writes).

The page shows, per key segment, the naive composition beside the edited result (Fig. 7), the
solution group in ``(L, theta_A, theta_B)`` with the chosen solution and the truth marked, and
the survivors per constraint; the first-person views (Fig. 8); the MHVs by ``t_end`` and by
label (Figs. 3, 4); the root paths of both actors before and after the path optimisation with
the linear-interpolation baseline; the quality metrics; the timings and versions. Every image is
embedded (base64), so the page can be mailed or archived alone.
"""
from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["report_plots", "write_report"]


def _mm(metres) -> str:
    return "none" if metres is None else f"{metres * 1000:.0f} mm"


def _mesh_words(check) -> str:
    """The frame-mesh check of a key's contact, in words."""
    if not check:
        return "not checked"
    where = f"A frame {check['source_frame_A']}, B frame {check['source_frame_B']}"
    if check["real"]:
        return (f"real ({where}: {check['rays_hit']} rays meet B within e_c, nearest "
                f"{_mm(check['smallest_distance_m'])})")
    return f"<b>only at voxel resolution</b> ({where}: no ray meets B within e_c)"


def _img(path: Path, alt: str, width: str = "100%") -> str:
    if not path.exists():
        return f"<p><em>{html.escape(alt)}: not rendered</em></p>"
    data = base64.b64encode(path.read_bytes()).decode()
    return (f'<figure><img alt="{html.escape(alt)}" style="max-width:{width}" '
            f'src="data:image/png;base64,{data}"><figcaption>{html.escape(alt)}</figcaption></figure>')


def _fig(fig, *, dpi: int = 90, pad_inches: float = 0.1) -> str:
    """`fig` as an embedded PNG at `dpi`, cropped to its artists plus `pad_inches` (what
    ``savefig(bbox_inches="tight")`` writes, drawn once instead of twice: the crop is taken
    from the one full-size drawing, rounded to whole pixels)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image
    import matplotlib.pyplot as plt

    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    box = fig.get_tightbbox(canvas.get_renderer()).padded(pad_inches)   # inches
    rgba = np.asarray(canvas.buffer_rgba())
    height = rgba.shape[0]
    left, top = round(box.x0 * dpi), round(height - box.y1 * dpi)
    w, h = int(box.width * dpi), int(box.height * dpi)
    out = np.empty((h, w, 4), np.uint8)
    out[...] = np.round(np.asarray(fig.get_facecolor()) * 255).astype(np.uint8)
    src = rgba[max(top, 0):top + h, max(left, 0):left + w]
    out[max(-top, 0):max(-top, 0) + src.shape[0], max(-left, 0):max(-left, 0) + src.shape[1]] = src
    plt.close(fig)
    buf = io.BytesIO()
    Image.fromarray(out, "RGBA").save(buf, format="png", dpi=(dpi, dpi))
    return f'<img style="max-width:100%" src="data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}">'


def _num(value, fmt: str) -> str:
    """`value` formatted, ``-`` when it is missing."""
    return "-" if value is None else format(value, fmt)


def _table(rows: list[list], head: list[str]) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _solutions(path: Path) -> dict[str, np.ndarray]:
    """The columns ``x, y, phi, L, theta_A, theta_B`` of a solutions CSV, (n,) float each."""
    from .search.result import SOLUTION_COLUMNS, read_solution_columns

    table = read_solution_columns(path, SOLUTION_COLUMNS)
    return {c: table[:, i] for i, c in enumerate(SOLUTION_COLUMNS)}


def _visible(x: np.ndarray, y: np.ndarray, *, cells: int = 300) -> np.ndarray:
    """Indices (ascending) of the points of a scatter that can show: of the points in one cell
    of a `cells` x `cells` grid over their box (about a pixel of the report's plots, whose
    markers are 2.5 pixels wide) the last one drawn, which covers the others, and the points
    at the box's edges, which set the axis limits. Half a million poses draw in a second."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) <= 4 * cells:
        return np.arange(len(x))
    lo_x, lo_y = x.min(), y.min()
    ix = np.minimum(((x - lo_x) * (cells / max(x.max() - lo_x, 1e-12))).astype(np.int64), cells)
    iy = np.minimum(((y - lo_y) * (cells / max(y.max() - lo_y, 1e-12))).astype(np.int64), cells)
    last = np.full((cells + 1) ** 2, -1, np.int64)
    np.maximum.at(last, ix * (cells + 1) + iy, np.arange(len(x)))   # O(n), no sort
    edges = [x.argmin(), x.argmax(), y.argmin(), y.argmax()]
    return np.unique(np.concatenate([last[last >= 0], edges]))


def _group_plot(sol, chosen, truth, family=None) -> str:
    """The group in ``(theta_A, L)``, ``(theta_B, L)`` and plan view ``(x, y)``, with the
    poses of the equally good chains (`family`: result.json ``choice.family`` entry) and the
    chosen one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = np.asarray(family["rows"], dtype=np.int64) if family else np.zeros(0, np.int64)
    rows = rows[rows < len(sol["L"])]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), layout="constrained")
    for ax, (xa, ya) in zip(axes, (("theta_A", "L"), ("theta_B", "L"), ("x", "y"))):
        c = sol["theta_B" if xa == "theta_A" else "theta_A"]
        keep = _visible(sol[xa], sol[ya])
        # discs of 3.5 pt filled, no edge: what s=4 with its default 1.5 pt edge of the face
        # colour draws, at a third less of the drawing's time
        sc = ax.scatter(sol[xa][keep], sol[ya][keep], c=c[keep], s=3.5 ** 2, linewidths=0,
                        cmap="viridis", rasterized=True,
                        **({"vmin": c.min(), "vmax": c.max()} if len(c) else {}))
        if len(rows) > 1:
            keep = rows[_visible(sol[xa][rows], sol[ya][rows])]
            ax.scatter(sol[xa][keep], sol[ya][keep], s=9, facecolors="none",
                       edgecolors="tab:orange", lw=0.6, label="equally good", rasterized=True)
        ax.plot(chosen[xa], chosen[ya], "r*", ms=14, label="chosen")
        if truth is not None and xa in truth:
            ax.plot(truth[xa], truth[ya], "kx", ms=11, mew=2, label="truth")
        ax.set_xlabel(f"{xa} ({'m' if xa == 'x' else 'deg'})")
        ax.set_ylabel(f"{ya} (m)")
        fig.colorbar(sc, ax=ax, label="theta_B (deg)" if xa == "theta_A" else "theta_A (deg)")
    axes[2].set_aspect("equal", adjustable="datalim")
    axes[0].legend(loc="best", fontsize=8)
    title = f"solution group: {len(sol['L'])} poses"
    if family:
        title += f"; {family['poses']} on equally good chains"
        if family.get("margin") is not None:
            title += f"; chosen pose {family['margin']:.2f} grid steps inside"
    fig.suptitle(title)
    return _fig(fig)


def _paths_plot(roots: dict, timeline_keys: list) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), layout="constrained")
    cycle = ("tab:orange", "tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:pink")
    colours = {a: cycle[i % len(cycle)] for i, a in enumerate(roots)}
    for a, r in roots.items():
        orig = np.array(r["original"])
        axes[0].plot(orig[:, 0], orig[:, 1], color=colours[a], label=f"{a} as captured")
        axes[0].plot(*orig[0, :2], "o", color=colours[a])
        ed = np.array(r["edited"])
        lin = np.array(r["linear"])
        axes[1].plot(lin[:, 0], lin[:, 1], ":", color=colours[a], label=f"{a} linear baseline")
        axes[1].plot(ed[:, 0], ed[:, 1], color=colours[a], label=f"{a} edited (NLP)")
        axes[1].plot(*ed[0, :2], "o", color=colours[a])
        for k0, k1 in timeline_keys:
            axes[1].plot(ed[k0:k1, 0], ed[k0:k1, 1], color=colours[a], lw=4, alpha=0.5)
    axes[0].set_title("roots in each capture's own coordinates")
    axes[1].set_title("edited scene (thick: key segments)")
    for ax in axes:
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7)
    return _fig(fig)


def _frames_plot(frames: dict, timeline_keys: list) -> str:
    """Overlap volume of the forbidden pairs on every timeline frame (metrics.frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 2.6), layout="constrained")
    for k0, k1 in timeline_keys:
        ax.axvspan(k0 - 0.5, k1 - 0.5, color="0.88", lw=0)
    if "pairs" in frames:  # a scene of N actors: one bar series per pair
        series = {n: np.array(p["volume_m3"]) * 1e6 for n, p in frames["pairs"].items()}
        for n, v in series.items():
            ax.bar(np.arange(len(v)), v, width=1.0, alpha=0.6, label=f"pair {n}")
        vol = next(iter(series.values()), np.zeros(0))
    else:
        vol = np.array(frames["volume_m3"]) * 1e6
        ax.bar(np.arange(len(vol)), vol, width=1.0, color="tab:red")
    ax.axhline(frames["tolerance_m3"] * 1e6, color="k", ls=":", lw=1, label="tolerance")
    ax.set_xlim(-0.5, len(vol) - 0.5)
    ax.set_xlabel("timeline frame (grey: key segments)")
    ax.set_ylabel("overlap (cm$^3$)")
    ax.legend(fontsize=7, loc="upper right")
    return _fig(fig)


def _collision_name(c: dict) -> str:
    """A collisions entry's segment (two actors) or its actors' transitions (a scene)."""
    if "segment" in c:
        return str(c["segment"])
    return " + ".join(f"{s['actor']} {s['frames']['timeline'][0]}..{s['frames']['timeline'][1]}"
                      for s in c.get("segments", []))


def _worst_before(c: dict) -> float:
    if "worst_before_m3" in c:
        return float(c["worst_before_m3"])
    return max((float(o["volume_m3"]) for o in c.get("overlapping_before", [])), default=0.0)


def _truth_keys(result: dict) -> dict:
    """Key name -> its entry of ``ground_truth.json`` beside the run's script (none: empty)."""
    truth_file = Path(result["script"]).parent / "ground_truth.json"
    if not truth_file.exists():
        return {}
    return {k["name"]: k for k in json.loads(truth_file.read_text()).get("key", [])}


PLOTS = ("group", "paths", "frames")


def report_plots(run: str | Path, *, groups: Mapping | None = None,
                 which: tuple = PLOTS, claim=None) -> dict[str, str]:
    """The plots of the report of the run folder `run`, each an embedded PNG (``<img>``):
    ``"group NAME"`` per key segment with solutions, ``"paths"`` and ``"frames"`` when the run
    has them, of the kinds in `which` (`PLOTS`). They need no renders, so ``mhvcsp demo`` draws
    the group plots in a second process while the first renders; `write_report` draws the
    kinds it is not given. `groups` as there. `claim(name)`: whether to draw the group plot of
    key `name` (`mhvcsp.parallel.Claims.claim`: both processes draw those the other has not).
    """
    from .search.result import SOLUTION_COLUMNS

    run = Path(run)
    result = json.loads((run / "result.json").read_text())
    truth = _truth_keys(result)
    families = {f["name"]: f for f in result.get("choice", {}).get("family", [])}
    plots = {}
    for k in result["key"] if "group" in which else ():
        name = k["name"]
        # the family's rows are rows of the refined group when the edit refined
        refined = bool(k.get("refined"))
        csv_path = run / "solutions" / f"{name}{'.refined' if refined else ''}.csv"
        in_memory = not refined and name in (groups or {})
        if k["solutions"] and (in_memory or csv_path.exists()) and (claim is None or claim(name)):
            sol = ({c: np.asarray(getattr(groups[name], c)) for c in SOLUTION_COLUMNS}
                   if in_memory else _solutions(csv_path))
            plots[f"group {name}"] = _group_plot(sol, k["chosen"], truth.get(name),
                                                 families.get(name))
    keys = [tuple(k["frames"]["timeline"]) for k in result["key"]]
    if "paths" in which and (run / "roots.json").exists():
        plots["paths"] = _paths_plot(json.loads((run / "roots.json").read_text()), keys)
    frames = result.get("metrics", {}).get("frames")
    if "frames" in which and frames:
        plots["frames"] = _frames_plot(frames, keys)
    return plots


def write_report(run: str | Path, path: str | Path, *, title: str = "mhvcsp edit report",
                 explanations: bool | dict = True, viewer: str | None = None,
                 groups: Mapping | None = None, plots: Mapping | None = None,
                 given: tuple = ()) -> Path:
    """Write the HTML report of the run folder `run` to `path`; return `path`.

    `viewer`: the interactive viewer's folder relative to the report (``mhvcsp view``), linked
    from the top and from every key segment.

    With `explanations`, each key segment shows ``mhvcsp explain`` of the ground truth (synthetic
    data) and of the chosen pose, computed from the run's cache (MHVs and solution groups) by
    `mhvcsp.explain.explain_run`, or taken from `explanations` when it is what that returned
    (``mhvcsp demo`` computes them once for the report and the viewer); the commands that print
    them are given even where the explanations could not be computed.

    `groups`: key name -> that key's `SolutionGroup` as the edit made it (``EditResult.searches``),
    plotted instead of reading ``solutions/NAME.csv`` again (which holds the same values).

    `plots`: what `report_plots` returned for this run, of the kinds `given` (the kinds not
    given are drawn here).
    """
    run = Path(run)
    path = Path(path)
    result = json.loads((run / "result.json").read_text())
    missing = tuple(kind for kind in PLOTS if kind not in given)
    plots = {**report_plots(run, groups=groups, which=missing), **(plots or {})}
    figs = run / "renders" / "figures"
    metrics = result.get("metrics", {})
    truth_rows = {t["name"]: t for t in metrics.get("truth", [])}
    parts = [f"<h1>{html.escape(title)}</h1>",
             f"<p>Edit script <code>{html.escape(result['script'])}</code>: "
             f"{result['frames']} timeline frames, {len(result['key'])} key segments, anchor "
             f"{result.get('anchor', 'A')}.</p>"]
    if viewer:
        v = html.escape(viewer.rstrip("/"))
        parts.append(f"<p>Interactive 4D viewer: <a href='{v}/index.html'>{v}/index.html</a> (browsers load "
                     f"it over HTTP only: <code>mhvcsp view {v} --serve</code> prints its address).</p>")
    summary = []
    for k in result["key"]:
        t = truth_rows.get(k["name"])
        summary.append([k["name"], k["solutions"], f"{k['seconds']:.3f}",
                        f"{k['chosen']['L']:.3f}", f"{k['chosen']['theta_A']:.1f}",
                        f"{k['chosen']['theta_B']:.1f}",
                        "-" if t is None else f"{t['error_mm']:.1f} mm / {t['error_deg']:.1f} deg",
                        "-" if t is None else ("yes" if t["truth_in_group"] else "NO")])
    if explanations is True or explanations is False:
        from .explain import explain_run

        why = explain_run(run) if explanations else {}
    else:
        why = explanations
    parts.append("<h2>Key segments</h2>")
    parts.append(_table(summary, ["key", "solutions", "search s", "L (m)", "theta_A",
                                  "theta_B", "chosen vs truth", "truth in group"]))
    choice = result.get("choice", {})
    families = {f["name"]: f for f in choice.get("family", [])}
    eg = choice.get("equally_good")
    if eg:
        rule = (f"the chain deepest inside its groups was chosen: its margin, the smallest "
                f"distance of its poses to a pose outside their group, is {eg['margin']:.2f} "
                "grid steps" if "margin" in eg else "the most central one was chosen")
        parts.append(f"<p>The equally good chains (within {eg['tie']:.2g} m&sup2; of the "
                     f"optimum) pass through {eg.get('poses', '?')} poses and end at "
                     f"{eg['solutions']}, spread up to {eg['spread_m'] * 1000:.0f} mm and "
                     f"{eg['spread_deg']:.1f} degrees from their key's centre; {rule} "
                     "(METHOD.md 7).</p>")
        if families:
            parts.append(_table([[n, f["poses"], _num(f.get("spread_mm"), ".0f"),
                                  _num(f.get("spread_deg"), ".1f"), _num(f["margin"], ".2f")]
                                 for n, f in families.items()],
                                ["key", "poses on equally good chains", "spread (mm)",
                                 "spread (deg)", "chosen margin (grid steps)"]))
    shown: set = set()
    for k in result["key"]:
        name = k["name"]
        parts.append(f"<h3>{html.escape(name)}</h3>")
        span = (k.get("frames") or {}).get("timeline")
        if viewer and span:
            q = f"frame={int(span[1]) - 1}&amp;key={html.escape(name)}"
            parts.append(f"<p><a href='{html.escape(viewer.rstrip('/'))}/index.html?{q}'>open {html.escape(name)} "
                         "in the viewer</a></p>")
        parts.append(_img(figs / f"fig7_naive_vs_edited_{name}.png",
                          f"Fig. 7: naive composition (left) and edited result (right), {name}"))
        surv = [[s["stage"], s["poses"]] for s in k["survivors"]]
        parts.append(_table(surv, ["after", "poses left"]))
        parts.append(plots.get(f"group {name}", ""))
        mk = next((m for m in metrics.get("key", []) if m["name"] == name), None)
        if mk:
            c = mk.get("contact", {})
            parts.append(
                f"<p>Contact at the chosen placement (rays): {c.get('points', 0)} points, "
                f"frames {c.get('frames')}, labels "
                f"{html.escape(json.dumps(c.get('labels', {})))}, deepest penetration "
                f"{(c.get('largest_penetration_m') or 0) * 1000:.0f} mm, smallest gap "
                f"{_mm(c.get('smallest_gap_m'))}; on the frame meshes "
                f"{_mesh_words(c.get('mesh_check'))}; "
                f"largest interpenetration of the forbidden pairs: "
                f"{mk['interpenetration_m3']['max'] * 1e6:.1f} cm&sup3;.</p>")
        for row in why.get(name, []):
            parts.append(f"<p>Why the {html.escape(row.what)} pose is (not) a solution: "
                         f"<code>{html.escape(row.command)}</code></p>")
            if row.explanation is not None:
                parts.append(f"<pre>{html.escape(str(row.explanation))}</pre>")
        pair = list(k.get("between") or ("A", "B"))
        parts.append(_img(figs / f"fig8_first_person_{name}.png",
                          f"Fig. 8: first-person views of {' and '.join(pair)}, {name}"))
        for w in k.get("watch") or []:
            parts.append(f"<p>Watcher {html.escape(w['actor'])}: "
                         + ", ".join(f"sees {html.escape(a)} in {v['frames_seen']} of "
                                     f"{v['frames']} frames" for a, v in w["sees"].items())
                         + ("" if w["ok"] else " <strong>(not watching as asked)</strong>")
                         + ".</p>")
        if frozenset(pair) not in shown:  # Figs. 3 and 4 at the first key of each pair
            shown.add(frozenset(pair))
            for a in pair:
                parts.append(_img(figs / f"fig3_mhv_t_end_{name}_{a}.png",
                                  f"Fig. 3: MHV of {a} coloured by t_end, {name}", "48%"))
                parts.append(_img(figs / f"fig4_labels_{name}_{a}.png",
                                  f"Fig. 4: labelled surface of {a} (start / end / lateral), {name}",
                                  "48%"))
    if "paths" in plots:
        parts.append("<h2>Root paths (plan view)</h2>")
        parts.append(plots["paths"])
    frames = metrics.get("frames")
    if frames:
        sm = frames["summary"]
        where = sm.get("worst_segment") if "worst_segment" in sm else \
            f"pair {sm.get('worst_pair')}"
        parts.append("<h2>Interpenetration on every frame</h2>")
        parts.append(
            f"<p>{sm['frames_overlapping']} of {sm['frames']} timeline frames overlap by more than "
            f"{frames['tolerance_m3'] * 1e6:g} cm&sup3; (largest {sm['worst_m3'] * 1e6:.1f} cm&sup3; "
            f"at frame {sm['worst_frame']}, {html.escape(str(where))}), measured on the "
            f"edited frames' {frames['pitch_m'] * 1000:g} mm voxels ({html.escape(frames['method'])}).</p>")
        parts.append(plots.get("frames", ""))
    fixes = [[_collision_name(c), len(c["overlapping_before"]),
              f"{_worst_before(c) * 1e6:.1f}",
              c["rounds"], f"{c['objective'].get('increase', float('nan')):.3g}",
              "yes" if c["collision_free"] else
              "; ".join(f"frame {r['frame']}{' ' + r['pair'] if 'pair' in r else ''}: "
                        f"{r['volume_m3'] * 1e6:.1f} cm3" for r in c["remaining"])]
             for c in result.get("collisions", [])]
    if fixes:
        parts.append("<p>Transitional segments re-solved to keep the bodies apart (the actors "
                     "in transition at the same time together): frames that overlapped before, the worst volume then, solver rounds, "
                     "the increase of the paper's objective over the unconstrained paths.</p>")
        parts.append(_table(fixes, ["segment", "frames overlapping before", "worst cm3 before",
                                    "rounds", "objective increase", "collision-free"]))
        for c in result.get("collisions", []):
            if c["remaining"]:
                parts.append(f"<p><strong>{html.escape(_collision_name(c))}</strong>: "
                             f"{html.escape(c['remaining'][0]['suggestion'])}.</p>")
    placed = metrics.get("placement_truth")
    if placed:
        parts.append("<h2>Placed actors against the truth</h2>")
        parts.append(_table([[r["actor"], r["key"], f"{r['error_mm']:.1f}", f"{r['error_deg']:.1f}"]
                             for r in placed["rows"]], ["actor", "key", "root error (mm)",
                                                        "turn error (deg)"]))
    scene_paths = [t for t in result.get("transitional", []) if "between_keys" in t]
    if scene_paths:
        names = [k["name"] for k in result["key"]]
        parts.append("<h2>Transitional segments of every actor</h2>")
        parts.append(_table([[t["actor"], " to ".join(   # a re-solved head or tail: None
                                  ("the end" if n else "the start") if i is None else names[i]
                                  for n, i in enumerate(t["between_keys"])),
                              "..".join(str(v) for v in t["frames"]["timeline"]), t["method"],
                              f"{t['objective']:.4g}", "yes" if t["success"] else "NO",
                              f"{t['jump']['metres'] * 1000:.1f}"] for t in scene_paths],
                            ["actor", "between keys", "timeline frames", "method", "objective",
                             "solved", "jump mm"]))
    rows = []
    for t in metrics.get("transitional", []):
        lin = t.get("linear", {})
        rows.append([t["name"], t["actor"], t["method"], f"{t['acceleration_rms'] * 1000:.3f}",
                     f"{lin.get('acceleration_rms', float('nan')) * 1000:.3f}",
                     f"{t['velocity_rms'] * 1000:.3f}",
                     f"{lin.get('velocity_rms', float('nan')) * 1000:.3f}",
                     f"{t['jump_m'] * 1000:.1f}"])
    if rows:
        parts.append("<h2>Transitional segments</h2><p>RMS errors against the original motion, "
                     "mm/frame&sup2; and mm/frame: the path NLP beside linear interpolation of the "
                     "key edits.</p>")
        parts.append(_table(rows, ["segment", "actor", "method", "accel NLP", "accel linear",
                                   "vel NLP", "vel linear", "jump mm"]))
    sheets = sorted((run / "renders" / "sheet").glob("*.png"))
    if sheets:
        parts.append("<h2>The whole sequence</h2>" + "".join(
            _img(p, f"contact sheet ({p.stem})") for p in sheets))
    parts.append("<h2>Timings and versions</h2>")
    parts.append(_table([[k, f"{v:.3f}"] for k, v in result.get("timing", {}).items()],
                        ["stage", "seconds"]))
    parts.append(_table([[k, v] for k, v in result.get("versions", {}).items()],
                        ["package", "version"]))
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
             "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;"
             "padding:2px 8px;font-size:90%}figure{display:inline-block;margin:.3em}"
             "figcaption{font-size:85%;color:#555}pre{font-size:80%;white-space:pre-wrap;"
             "background:#f6f6f6;padding:.4em}")
    text = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path
