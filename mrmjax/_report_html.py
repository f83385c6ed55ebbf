"""One self-contained page per run folder, ``index.html``: the configuration,
the health flags, the metrics table and the figures, embedded as base64 data
URLs, so the page is one file that can be read offline or shared. No network,
no JavaScript; used by ``simulate``/``reproduce``, ``sweep``/``report`` and ``tune``.
"""

from __future__ import annotations

import base64
import html
import json
import pathlib

_MIME = {".png": "image/png", ".gif": "image/gif"}
_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1060px; color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.9em; } td, th { border: 1px solid #ccc; padding: 3px 8px; }
th { background: #f3f3f3; text-align: left; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.flag { display: inline-block; margin: 2px 6px 2px 0; padding: 2px 9px; border-radius: 10px; font-size: 0.9em; }
.ok { background: #d8f0d8; } .warn { background: #fbe9c0; } .bad { background: #f6c8c8; }
figure { display: inline-block; margin: 0.5em 1em 0.5em 0; vertical-align: top; }
figure img { max-width: 500px; border: 1px solid #eee; } figure.wide { display: block; }
figure.wide img { max-width: 100%; } figcaption { font-size: 0.8em; color: #555; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.82em; }
"""

#: A health flag: (label, "ok" | "warn" | "bad").
Flag = tuple[str, str]


def _esc(x) -> str:
    return html.escape(str(x))


def fmt(v) -> str:
    """A number as a table shows it (4 significant digits; ``–`` for none)."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def table(header: list[str], rows: list[list]) -> str:
    """An HTML table; numbers right-aligned and formatted by :func:`fmt`."""
    cell = lambda v: (f'<td class="num">{_esc(fmt(v))}</td>' if isinstance(v, (int, float)) and not isinstance(v, bool)
                      else f"<td>{_esc(fmt(v))}</td>")
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(v) for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def flags(items: list[Flag]) -> str:
    return "".join(f'<span class="flag {kind}">{_esc(label)}</span>' for label, kind in items)


def _width(raw: bytes) -> int | None:
    """A PNG's or GIF's width in pixels, from its header."""
    if raw[:8] == b"\x89PNG\r\n\x1a\n":
        return int.from_bytes(raw[16:20], "big")
    if raw[:4] == b"GIF8":
        return int.from_bytes(raw[6:8], "little")
    return None


def figures(paths: list[pathlib.Path]) -> str:
    """Each existing PNG/GIF, embedded; a missing one is named, not silently dropped."""
    out = []
    for p in paths:
        p = pathlib.Path(p)
        if not p.is_file():
            out.append(f"<p>missing figure: {_esc(p.name)}</p>")
            continue
        raw = p.read_bytes()
        width = _width(raw)
        wide = ' class="wide"' if width and width > 1000 else ""
        data = base64.b64encode(raw).decode("ascii")
        out.append(f'<figure{wide}><img alt="{_esc(p.name)}" src="data:{_MIME[p.suffix.lower()]};base64,{data}">'
                   f"<figcaption>{_esc(p.name)}</figcaption></figure>")
    return "\n".join(out) if out else "<p>no figures</p>"


def _toml_lines(cfg: dict, prefix: str = "") -> list[str]:
    lines = [f"{k} = {json.dumps(v, default=str)}" for k, v in cfg.items() if not isinstance(v, dict)]
    for k, v in cfg.items():
        if isinstance(v, dict):
            lines += ["", f"[{prefix}{k}]"] + _toml_lines(v, f"{prefix}{k}.")
    return lines


def config(cfg) -> str:
    """A configuration dict as TOML-like text (tables as ``[a.b]``, values as JSON)."""
    text = "\n".join(_toml_lines(cfg)).strip() if isinstance(cfg, dict) else str(cfg)
    return f"<pre>{html.escape(text, quote=False)}</pre>"


def write(out: pathlib.Path, title: str, sections: list[tuple[str, str]]) -> pathlib.Path:
    """``out/index.html`` from ``(heading, HTML)`` sections; returns its path."""
    body = "\n".join(f"<h2>{_esc(h)}</h2>\n{content}" for h, content in sections)
    page = (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title>\n'
            f"<style>{_STYLE}</style></head>\n<body><h1>{_esc(title)}</h1>\n{body}\n</body></html>\n")
    path = pathlib.Path(out) / "index.html"
    path.write_text(page, encoding="utf-8")
    return path


# -- the three kinds of run folder -------------------------------------------------------
_TIMES = ("2", "5", "10", "20", "end")


def simulation_flags(m: dict) -> list[Flag]:
    """A ``metrics.json`` entry's health: non-finite, stalled, damping, settled."""
    out = [("non-finite values", "bad") if m["nonfinite"] else ("all values finite", "ok"),
           ("integrator stalled", "bad") if m.get("stalled") else ("integrator did not stall", "ok"),
           (f"damping active (min |det Ĵ| = {fmt(m['min_det_jhat'])})", "warn") if m["damping_active"]
           else ("damping never active", "ok")]
    if m.get("drives", m["controller"] != "observer"):
        st = m["settle_time_1e-2"]
        out.append((f"settled below 1e-2 m at {fmt(st)} s", "ok") if st is not None
                   else ("not settled below 1e-2 m", "warn"))
    return out


def simulation_page(out: pathlib.Path, metrics: dict) -> pathlib.Path:
    """``index.html`` of a ``simulate``/``reproduce`` folder: per scenario its
    ``NAME.scenario.json``, health flags, metrics and figures (and animation)."""
    out = pathlib.Path(out)
    sections = []
    for name, m in metrics.items():
        what = "tracking_error" if m.get("drives", m["controller"] != "observer") else "observer_error"
        label = "max_i ‖X_i − X0‖ [m]" if what == "tracking_error" else "max_i ‖v̂_i − Ẋ0‖ [m/s]"
        rows = [[label] + [m[what][k] for k in _TIMES]]
        if what == "tracking_error":
            rows.append(["max_i ‖v̂_i − Ẋ0‖ [m/s]"] + [m["observer_error"][k] for k in _TIMES])
        scalars = [["horizon [s]", m["horizon"]], ["controller", m["controller"]],
                   ["settle time 1e-2 [s]", m["settle_time_1e-2"]],
                   ["observer settle time 1e-3 [s]", m["observer_settle_time_1e-3"]],
                   ["peak |τ| [N·m]", m["peak_torque"]], ["peak |τ| after 1 s [N·m]", m["peak_torque_after_1s"]],
                   ["min |det Ĵ|", m["min_det_jhat"]], ["accepted / rejected steps",
                                                         f"{m['accepted_steps']} / {m['rejected_steps']}"],
                   ["wall time, compile included [s]", m["wall_s"]]]
        cfg_file = out / f"{name}.scenario.json"
        cfg = json.loads(cfg_file.read_text()) if cfg_file.is_file() else "(no NAME.scenario.json)"
        figs = [out / f for f in m.get("figures", [])] + ([out / m["animation"]] if "animation" in m else [])
        sections += [(f"{name}: health", flags(simulation_flags(m))),
                     (f"{name}: metrics", table(["at t [s]", *_TIMES], rows) + "<p></p>" +
                      table(["quantity", "value"], scalars)),
                     (f"{name}: figures", figures(figs)),
                     (f"{name}: configuration", config(cfg))]
    return write(out, f"mrmjax run: {', '.join(metrics)}", sections)


#: The sweep summary's columns (the Markdown table's too).
TABLE_HEADER = ["team", "n", "non-finite", "diverged", "settled", "final error mean / median / p95",
                "settling time mean / median / p95 (s)"]


def sweep_page(out: pathlib.Path, manifest: dict, body: dict, rows: list[list], plot_files: list,
               gains: list[list] | None = None) -> pathlib.Path:
    """``index.html`` of a sweep folder: its configuration (the manifest's),
    the counts of unhealthy scenarios, the summary table (``rows``, as
    :func:`mrmjax.sweep._cli.table_rows` gives them), the law's gains
    (``gains``: ``[name, low, high]`` rows, those of the sweep's law) and the
    report's plots."""
    n, done = body["n_scenarios"], body["n_complete"]
    health = [(f"{done}/{n} scenarios complete", "ok" if done == n else "warn"),
              (f"{body['n_nonfinite']} non-finite", "bad" if body["n_nonfinite"] else "ok"),
              (f"{body['n_diverged']} diverged", "bad" if body["n_diverged"] else "ok"),
              (f"{body['n_settled']} settled", "ok" if body["n_settled"] == done else "warn")]
    timing = body.get("timing")
    extra = "" if not timing else table(["timing", "value"], [[k, v] for k, v in timing.items()])
    sections = [("health", flags(health)), ("metrics", table(TABLE_HEADER, rows) + "<p></p>" + extra)]
    if gains:
        sections.append((f"gains of {manifest['config'].get('controller', 'the law')}",
                         table(["gain", "low", "high"], gains)))
    sections += [("figures", figures(plot_files) if plot_files else "<p>no plots yet: run <code>mrmjax report "
                 "DIR</code></p>"), ("configuration", config(manifest["config"]))]
    return write(out, f"mrmjax sweep: {manifest['config']['name']}", sections)


def tune_page(out: pathlib.Path, cfg: dict, report: dict, history: list) -> pathlib.Path:
    """``index.html`` of a tuning folder: the tuning configuration, health
    (non-finite training steps, held-out non-finite fractions), the law's gains
    (those tuned, then the others as the base scenario has them) and
    the held-out metrics before / after, the loss and before / after figures."""
    bad_steps = sum(not h["finite"] for h in history)
    health = [(f"{bad_steps} of {len(history)} training steps non-finite (backed off)", "warn" if bad_steps else "ok")]
    base = report.get("base_gains", "paper gains")  # the "paper" entries: the base scenario's gains
    for who, label in (("paper", base), ("tuned", "tuned gains")):
        frac = report[who]["nonfinite_fraction"]
        health.append((f"{label}: {frac:.0%} of held-out runs non-finite", "bad" if frac else "ok"))
    gains = [[k, report["paper_gains"][k], report["tuned_gains"][k]] for k in report["tuned_gains"]]
    gains += [[f"{k} (not tuned)", v, v] for k, v in report.get("fixed_gains", {}).items()]  # the law's others
    keys = ("ise_mean", "ise_max", "settle_time_median", "settled_fraction", "peak_torque_max", "nonfinite_fraction")
    rows = [[k, report["paper"][k], report["tuned"][k]] for k in keys]
    if "ise_mean_ratio" in report:
        rows.append([f"ise_mean ratio (tuned / {base})", None, report["ise_mean_ratio"]])
    if "peak_torque_ratio" in report:
        rows.append([f"peak_torque_max ratio (tuned / {base})", None, report["peak_torque_ratio"]])
    sections = [("health", flags(health)),
                (f"gains of {report['law']}" if "law" in report else "gains", table(["gain", base, "tuned"], gains)),
                (f"held-out metrics ({report['paper']['n']} scenarios, {report['evaluation_horizon']:g} s)",
                 table(["metric", base, "tuned gains"], rows)),
                ("figures", figures([pathlib.Path(out) / f for f in report["figures"]])),
                ("configuration", config(cfg))]
    val = report.get("validation")
    if val and val["history"]:
        vrows = [[e["after_steps"], e["ise_mean"], e["peak_torque_max"], e["nonfinite_fraction"]] for e in val["history"]]
        sections.insert(3, (f"validation ({val['n']} scenarios, seed {val['seed']}, {val['horizon']:g} s): "
                            f"kept the gains after {val['kept_after_steps']} steps",
                            table(["after steps", "ise_mean", "peak_torque_max", "nonfinite_fraction"], vrows)))
    return write(out, f"mrmjax tune: {cfg.get('scenario', '')}", sections)
