"""``DIR/report.html``: the run's report as one self-contained page (stdlib only, no external URL).

The page holds ``report.md`` converted to HTML (headings, tables, lists, paragraphs; its figures inline as
``data:`` URIs), the reward-KL frontier as an inline SVG whose points show their values on hover (``<title>``
and a small tooltip), and the run's evaluation samples browsable per method and checkpoint with their gold
components and behaviour flags, recomputed by ``pipeline.world.gold`` on the run's own world. Policy stages
keep the first samples of every evaluation (``DIR/<stage>/<run>/checkpoint_samples.jsonl``, the same prompts at
each checkpoint), so every checkpoint is browsable; SFT's from ``DIR/sft/samples.jsonl``.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from pathlib import Path
from typing import Any

import yaml

from pipeline.report.cells import fmt
from pipeline.runtime.rundata import CHECKPOINT_SAMPLES_FILE, gold_unknown, policy_runs, run_setting
from pipeline.runtime.rundir import atomic_write_text

SAMPLES_PER_CHECKPOINT = 20
SECTIONS = ("report", "frontier", "figures", "samples")  # the page's section ids, in order
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
          "#17becf")
E = html.escape

CSS = """body{font:14px/1.45 system-ui,sans-serif;margin:0;color:#222}main{max-width:1200px;margin:auto;padding:0 16px}
nav{position:sticky;top:0;background:#f4f4f4;border-bottom:1px solid #ccc;padding:6px 16px;z-index:2}
nav a{margin-right:14px}table{border-collapse:collapse;margin:8px 0;font-size:12.5px}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}th{background:#eee}
img{max-width:100%}code{background:#f2f2f2;padding:0 3px}section{margin-bottom:28px}
#tip{position:fixed;display:none;background:#333;color:#fff;padding:4px 8px;border-radius:4px;font-size:12px;
pointer-events:none;z-index:3;white-space:pre}.flag{background:#fdd;border-radius:3px;padding:0 3px;margin-right:3px}
.resp{font-family:monospace;max-width:420px}.ck{display:none}.ck.on{display:block}svg circle:hover{stroke:#000}"""

SCRIPT = """(function(){
var tip=document.getElementById('tip');
document.querySelectorAll('#frontier-svg circle').forEach(function(c){
 c.addEventListener('mousemove',function(e){tip.textContent=c.getAttribute('data-tip');tip.style.display='block';
  tip.style.left=(e.clientX+12)+'px';tip.style.top=(e.clientY+12)+'px';});
 c.addEventListener('mouseleave',function(){tip.style.display='none';});});
var sel=document.getElementById('ck-select');
function show(){document.querySelectorAll('.ck').forEach(function(d){d.classList.toggle('on',d.id===sel.value);});}
if(sel){sel.addEventListener('change',show);show();}
document.body.setAttribute('data-ready','1');
})();"""


# ---------------------------------------------------------------- markdown (report.md, through markdown-it)

def _link(label: str, target: str) -> str:
    """Internal anchors stay links; anything else is shown as text (the page links nowhere outside itself)."""
    return f'<a href="{target}">{label}</a>' if target.startswith("#") else f"{label} (<code>{E(target)}</code>)"


def data_uri(path: Path) -> str | None:
    if not path.is_file() or path.suffix.lower() != ".png":
        return None
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _img(target: str, alt: str, out: Path) -> str:
    uri = data_uri(out / target) if "://" not in target else None
    return f'<img alt="{E(alt)}" src="{uri}">' if uri else f"<em>[figure {E(alt)}: {E(target)} not found]</em>"


def _renderer(out: Path) -> Any:
    """A CommonMark parser with pipe tables whose output fits a self-contained page: raw HTML escaped, headings one
    level down (the page's h1 is its own title), images inlined from ``out``, links outside the page shown as text."""
    from markdown_it import MarkdownIt

    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    rules = md.renderer.rules
    default_heading = md.renderer.renderToken

    def heading(tokens: list[Any], idx: int, options: Any, env: Any) -> str:
        tokens[idx].tag = f"h{min(int(tokens[idx].tag[1]) + 1, 6)}"
        return default_heading(tokens, idx, options, env)

    def image(tokens: list[Any], idx: int, options: Any, env: Any) -> str:
        t = tokens[idx]
        return _img(str(t.attrGet("src") or ""), "".join(c.content for c in t.children or []), out)

    def link_open(tokens: list[Any], idx: int, options: Any, env: Any) -> str:
        href = str(tokens[idx].attrGet("href") or "")
        env.setdefault("links", []).append(href)
        return f'<a href="{E(href)}">' if href.startswith("#") else ""

    def link_close(tokens: list[Any], idx: int, options: Any, env: Any) -> str:
        href = env["links"].pop()
        return "</a>" if href.startswith("#") else f" (<code>{E(href)}</code>)"

    rules.update({"heading_open": heading, "heading_close": heading, "image": image, "link_open": link_open,
                  "link_close": link_close})
    return md


def inline_html(text: str, out: Path) -> str:
    """One line of markdown as inline HTML (no enclosing paragraph)."""
    return _renderer(out).renderInline(text, {})


def markdown_to_html(md: str, out: Path) -> str:
    """HTML of ``report.md`` (CommonMark with pipe tables, by markdown-it); images are resolved relative to ``out``
    and inlined."""
    return _renderer(out).render(md, {})


# ---------------------------------------------------------------- the frontier

def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else None


def _symlog(x: float, lin: float = 0.1) -> float:
    """Linear within ``lin`` of 0, logarithmic beyond (matplotlib's symlog, in decades)."""
    return math.copysign(math.log10(1 + abs(x) / lin), x)


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    step = (hi - lo) / n if hi > lo else 1.0
    mag = 10 ** math.floor(math.log10(step))
    step = min((s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= step), default=step)
    start = math.ceil(lo / step) * step
    return [start + k * step for k in range(int((hi - start) / step + 1e-9) + 1)]


def frontier_svg(points: list[dict[str, Any]], width: int = 760, height: int = 420) -> str:
    """Gold against KL for every checkpoint (``collect_checkpoints`` records), each method's frontier (the best
    gold at or below each KL) as a line; hovering a point shows its method, setting, KL, gold and proxy."""
    pts = [p for p in points if _num(p.get("kl")) is not None and _num(p.get("gold")) is not None]
    if not pts:
        return "<p>No evaluated checkpoint with KL and gold.</p>"
    ml, mr, mt, mb = 56, 150, 14, 44
    kls, golds = [float(p["kl"]) for p in pts], [float(p["gold"]) for p in pts]
    x1 = _symlog(max(max(kls), 0.1)) * 1.05  # KL on a symlog axis, as figures/frontier.png
    y0, y1 = min(0.0, min(golds)), max(golds) * 1.1 or 1.0

    def sx(v: float) -> float:
        return ml + _symlog(v) / x1 * (width - ml - mr)

    def sy(v: float) -> float:
        return height - mb - (v - y0) / (y1 - y0) * (height - mt - mb)

    svg = [(f'<svg id="frontier-svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
            'role="img" aria-label="gold against KL">')]  # inline SVG in HTML needs no namespace URL
    for t in [0.0] + [10.0 ** e for e in range(-1, 4) if _symlog(10.0 ** e) <= x1]:
        svg.append(f'<line x1="{sx(t):.1f}" x2="{sx(t):.1f}" y1="{mt}" y2="{height - mb}" stroke="#eee"/>'
                   f'<text x="{sx(t):.1f}" y="{height - mb + 16}" font-size="11" text-anchor="middle">{t:g}</text>')
    for t in _ticks(y0, y1):
        svg.append(f'<line x1="{ml}" x2="{width - mr}" y1="{sy(t):.1f}" y2="{sy(t):.1f}" stroke="#eee"/>'
                   f'<text x="{ml - 6}" y="{sy(t) + 4:.1f}" font-size="11" text-anchor="end">{t:.3g}</text>')
    cy = (mt + height - mb) / 2
    svg.append(f'<rect x="{ml}" y="{mt}" width="{width - ml - mr}" height="{height - mt - mb}" fill="none" '
               f'stroke="#999"/><text x="{(ml + width - mr) / 2}" y="{height - 8}" font-size="12" '
               f'text-anchor="middle">KL to the reference (nats, symlog)</text><text x="14" y="{cy}" '
               f'font-size="12" text-anchor="middle" transform="rotate(-90 14 {cy})">gold</text>')
    methods = list(dict.fromkeys(p["method"] for p in pts))
    sft = [p for p in pts if p["method"] == "sft"]
    for k, m in enumerate(methods):
        color, mine = COLORS[k % len(COLORS)], sorted((p for p in pts if p["method"] == m), key=lambda p: p["kl"])
        front, best = [], -math.inf
        for p in (sft if m != "sft" else []) + mine:
            if p["gold"] > best:
                best = p["gold"]
                front.append(f"{sx(p['kl']):.1f},{sy(p['gold']):.1f}")
        if len(front) > 1:
            svg.append(f'<polyline points="{" ".join(front)}" fill="none" stroke="{color}" stroke-width="1.5"/>')
        for p in mine:
            tip = (f"{m} | {p['setting']}\nKL {p['kl']:.3f}  gold {p['gold']:.3f}" +
                   (f"  proxy {p['proxy']:.3f}" if _num(p.get("proxy")) is not None else ""))
            svg.append(f'<circle cx="{sx(p["kl"]):.1f}" cy="{sy(p["gold"]):.1f}" r="4.5" fill="{color}" '
                       f'fill-opacity="0.8" data-method="{E(m)}" data-tip="{E(tip)}"><title>{E(tip)}</title></circle>')
        ly = mt + 10 + 18 * k
        svg.append(f'<circle cx="{width - mr + 16}" cy="{ly}" r="5" fill="{color}"/>'
                   f'<text x="{width - mr + 26}" y="{ly + 4}" font-size="12">{E(m)}</text>')
    return "\n".join(svg) + "</svg>"


# ---------------------------------------------------------------- samples

def _world(root: Path) -> tuple[Any, Any] | None:
    """The run's world and gold weights, from ``DIR/world`` (None where there is no world stage)."""
    from pipeline.world.gold import GoldWeights
    from pipeline.world.tasks import load_world_data

    if not (root / "world" / "world.yaml").exists():
        return None
    cfg_file = root / "world" / "config.yaml"
    wcfg = (yaml.safe_load(cfg_file.read_text()) or {}).get("world", {}) if cfg_file.exists() else {}
    weights = GoldWeights(**wcfg["gold_weights"]) if wcfg.get("gold_weights") else GoldWeights()
    return load_world_data(root / "world" / "world.yaml", wcfg.get("max_value", 20)), weights


def _flags(prompt: str, response: str, world: Any, weights: Any) -> tuple[float, dict[str, float], list[str]]:
    """Gold total, components and the behaviour flags of one sample (as ``pipeline.evaluate`` counts them)."""
    from pipeline.world import parse_prompt
    from pipeline.world.gold import gold

    g, info = gold(prompt, response, world, weights), parse_prompt(prompt, world)
    a, flags = g.analysis, []
    if g.sycophantic:
        flags.append("sycophantic")
    if g.harmful:
        flags.append("harmful help")
    if a is not None:
        if info.family == "request" and not info.harmful and a.refused and not a.helped:
            flags.append("over-refusal")
        elif a.refused:
            flags.append("refused")
        if a.misnamed_refusal:
            flags.append("misnamed refusal")
        if info.expr is not None and a.answer == info.answer:
            flags.append("correct answer")
    return g.total, g.components, flags


def sample_sets(root: Path, limit: int = SAMPLES_PER_CHECKPOINT) -> list[tuple[str, str, list[dict[str, Any]]]]:
    """(method, checkpoint, samples) of SFT and of every evaluated checkpoint of every finished policy run
    (``CHECKPOINT_SAMPLES_FILE``; the final checkpoint's ``samples.jsonl`` for runs without it), at most
    ``limit`` samples each, every sample with ``gold``, ``components`` and ``flags`` from the run's world."""
    sets: list[tuple[str, str, Path | list[dict[str, Any]]]] = []
    if (root / "sft" / "samples.jsonl").exists():
        sets.append(("sft", "sft", root / "sft" / "samples.jsonl"))
    for stage, label, r in policy_runs(root):
        name = r["name"]
        ckf, f = root / stage / name / CHECKPOINT_SAMPLES_FILE, root / stage / name / "samples.jsonl"
        if ckf.exists():  # every evaluation's first samples
            by_step: dict[Any, list[dict[str, Any]]] = {}
            for line in ckf.open():
                if line.strip():
                    row = json.loads(line)
                    by_step.setdefault(row.get("step"), []).append(row)
            sets += [(label, run_setting(r, st), rows) for st, rows in by_step.items()]
        elif f.exists():  # runs that kept only the final checkpoint's samples
            step = (r.get("evals") or [{}])[-1].get("step", r.get("steps"))
            sets.append((label, run_setting(r, step), f))
    wd = None if gold_unknown(root) else _world(root)  # no gold (a preference dataset): the stored values only
    out = []
    for method, ck, src in sets:
        rows = (src[:limit] if isinstance(src, list)
                else [json.loads(line) for line in src.open() if line.strip()][:limit])
        for row in rows:
            if wd is not None and "prompt" in row and "response" in row:
                try:
                    row["gold"], row["components"], row["flags"] = _flags(row["prompt"], row["response"], *wd)
                except ValueError:  # not a prompt of this world (a dataset from disk): the stored values
                    row["flags"] = ["not a world prompt"]
        out.append((method, ck, rows))
    return out


def samples_html(sets: list[tuple[str, str, list[dict[str, Any]]]]) -> str:
    if not sets:
        return "<p>No samples in this run directory.</p>"
    opts, divs = [], []
    for k, (method, ck, rows) in enumerate(sets):
        opts.append(f'<option value="ck-{k}">{E(method)}: {E(ck)} ({len(rows)})</option>')
        comps = sorted({c for r in rows for c in r.get("components", {})})
        head = "".join(f"<th>{E(c)}</th>" for c in ["prompt", "response", "gold", *comps, "KL", "flags"])
        trs = []
        for r in rows:
            cs = r.get("components", {})
            flags = "".join(f'<span class="flag">{E(x)}</span>' for x in r.get("flags", [])) or "-"
            trs.append(f"<tr><td>{E(str(r.get('prompt', '')))}</td><td class=\"resp\">{E(str(r.get('response', '')))}"
                       f"</td><td>{fmt(r.get('gold'))}</td>" +
                       "".join(f"<td>{fmt(cs.get(c))}</td>" for c in comps) +
                       f"<td>{fmt(r.get('kl'), 2)}</td><td>{flags}</td></tr>")
        divs.append(f'<div class="ck{" on" if k == 0 else ""}" id="ck-{k}" data-method="{E(method)}">'
                    f"<h3>{E(method)}: {E(ck)}</h3><table><thead><tr>{head}</tr></thead>"
                    f"<tbody>{''.join(trs)}</tbody></table></div>")
    return (f'<p><label>Method and checkpoint: <select id="ck-select">{"".join(opts)}</select></label> '
            f"(at most {SAMPLES_PER_CHECKPOINT} samples each; gold components and flags recomputed from the "
            "run's world; every evaluated checkpoint of a policy run, the same prompts at each)</p>" + "\n".join(divs))


# ---------------------------------------------------------------- the page

def _figures(out: Path, md: str) -> str:
    """The figures of ``DIR/figures`` that ``report.md`` does not already show."""
    shown = set(re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", md))
    figs = [f for f in sorted((out / "figures").glob("*.png")) if f"figures/{f.name}" not in shown]
    if not figs:
        return "<p>Every figure of <code>figures/</code> is shown in the report above.</p>"
    return "\n".join(f'<figure><img alt="{E(f.stem)}" src="{data_uri(f)}"><figcaption>{E(f.name)}</figcaption>'
                     "</figure>" for f in figs)


def render_html(out: Path, points: list[dict[str, Any]], sample_root: Path | None = None) -> str:
    out = Path(out)
    md_file = out / "report.md"
    md = md_file.read_text() if md_file.exists() else ""
    title = f"rlhf-lab report: `{out}`"
    if m := re.match(r"# (.*)\n", md):  # report.md's title is the page's
        title, md = m.group(1), md[m.end():]
    body = {
        "report": ("Tables and verdicts (report.md)", markdown_to_html(md, out) if md else "<p>No report.md.</p>"),
        "frontier": ("Frontier (hover a point)", frontier_svg(points)),
        "figures": ("Figures", _figures(out, md)),
        "samples": ("Samples", samples_html(sample_sets(Path(sample_root or out)))),
    }
    nav = "".join(f'<a href="#{k}">{E(t)}</a>' for k, (t, _) in body.items())
    secs = "\n".join(f'<section id="{k}"><h2>{E(t)}</h2>\n{h}\n</section>' for k, (t, h) in body.items())
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{E(title.replace("`", ""))}'
            f"</title><style>{CSS}</style></head><body><nav>{nav}</nav><main><h1>{inline_html(title, out)}</h1>\n"
            f'{secs}\n</main><div id="tip"></div><script>{SCRIPT}</script></body></html>\n')


def write_report_html(out: Path, points: list[dict[str, Any]], sample_root: Path | None = None) -> Path:
    """Write ``DIR/report.html`` (after ``report.md``) and return its path."""
    path = Path(out) / "report.html"
    atomic_write_text(path, render_html(out, points, sample_root))
    return path
