"""``report/index.html``: the annotated twin as a page the operator opens in a browser.

Why: the annotated twin is JSON for programs; the operator at the station wants to see, by leaf
id, what was measured and what each inspection attempt showed (the before/after images side by
side) without tools.  One static file, no scripts, no network: it links the run's own images by
relative paths, so the run directory can be copied or archived as it is.
"""

from __future__ import annotations

from html import escape

_STYLE = """
body{font-family:sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#eee}
td.l,th.l{text-align:left}
.leaf{border-top:2px solid #999;margin-top:1.5em;padding-top:.5em}
.att{display:inline-block;vertical-align:top;margin:.3em 1em .3em 0}
.att img{width:320px;border:1px solid #aaa;margin-right:4px}
.inspected{color:#176317}.short,.contact{color:#a05a00}.skipped,.not_inspected{color:#777}
"""


def _num(x, scale: float = 1.0, fmt: str = "{:.1f}") -> str:
    return "—" if x is None else fmt.format(float(x) * scale)


def _cov(x) -> str:
    return _num(x, 1.0, "{:.2f}")


def _params(p: dict | None) -> str:
    """π in words: θ, the primitive, d, φ and where the ring went."""
    if not p:
        return ""
    m, pl = p.get("manipulation") or {}, p.get("placement") or {}
    parts = [f"θ {_num(p.get('theta_rad'), 57.29577951308232, '{:.0f}')}°",
             escape(str(p.get("primitive", m.get("kind", "?"))))]
    if m:
        parts.append(f"d {_num(m.get('d_m'), 100.0)} cm, φ "
                     f"{_num(m.get('phi_rad'), 57.29577951308232, '{:.0f}')}°")
    if pl:
        parts.append(f"ring {escape(str(pl.get('side', '?')))} the blade, "
                     f"{_num(pl.get('offset_m'), 100.0)} cm along it")
    return ", ".join(parts)


def _leaf_section(c: dict, link) -> str:
    insp = c.get("inspection") or {}
    outcome = str(insp.get("outcome", "not_inspected"))
    shape = c.get("shape") or {}
    out = [f'<div class="leaf" id="leaf-{int(c["id"])}"><h3>Leaf {int(c["id"])} '
           f'<span class="{escape(outcome)}">{escape(outcome)}</span></h3>',
           f"<p>{escape(str(c.get('class', '')))}; length {_num(shape.get('length'), 100)} cm, "
           f"width {_num(shape.get('width'), 100)} cm, area {_num(shape.get('area'), 1e4)} cm², "
           f"height {_num(shape.get('height'), 100)} cm"]
    if insp.get("reason"):
        out.append(f"<br>{escape(str(insp['reason']))}")
    out.append("</p>")
    for a in insp.get("attempts", []):
        imgs = "".join(f'<a href="{escape(link(p))}"><img src="{escape(link(p))}" '
                       f'alt="leaf {int(c["id"])} attempt {int(a["attempt"])} {escape(role)}" '
                       f'title="{escape(role)}"></a>'
                       for role, p in sorted((a.get("images") or {}).items(),
                                             key=lambda kv: (kv[0] != "before", kv[0])))
        out.append(f'<div class="att"><b>attempt {int(a["attempt"])}</b>: coverage predicted '
                   f"{_cov(a.get('predicted'))}, achieved {_cov(a.get('achieved'))}; "
                   f"{_params(a.get('params'))}<br>{imgs}</div>")
    out.append("</div>")
    return "\n".join(out)


def render(annotated: dict, summary: dict, run_name: str, link=lambda p: f"../{p}") -> str:
    """The page's HTML.  ``link`` turns a run-relative path into the page's href (the page is in
    ``report/``, the images in ``inspection/``)."""
    leaves = [c for c in annotated.get("components", []) if "inspection" in c]
    leaves.sort(key=lambda c: int(c["id"]))
    rows = []
    for c in leaves:
        s, i = c.get("shape") or {}, c["inspection"]
        o = escape(str(i.get("outcome", "")))
        rows.append(
            f'<tr><td class="l"><a href="#leaf-{int(c["id"])}">{int(c["id"])}</a></td>'
            f'<td class="l">{escape(str(c.get("class", "")))}</td>'
            f"<td>{_num(s.get('length'), 100)}</td><td>{_num(s.get('width'), 100)}</td>"
            f"<td>{_num(s.get('area'), 1e4)}</td><td>{_num(s.get('height'), 100)}</td>"
            f'<td class="l {o}">{o}</td><td>{len(i.get("attempts", []))}</td>'
            f"<td>{_cov(i.get('predicted_coverage'))}</td>"
            f"<td>{_cov(i.get('achieved_coverage'))}</td></tr>")
    facts = ", ".join(
        f"{escape(k.replace('_', ' '))} {escape(_cov(v) if isinstance(v, float) else str(v))}"
        for k, v in summary.items() if k.startswith(("leaves_", "coverage_", "predicted_")))
    head = ('<tr><th class="l">leaf</th><th class="l">class</th><th>length cm</th>'
            '<th>width cm</th><th>area cm²</th><th>height cm</th><th class="l">outcome</th>'
            "<th>attempts</th><th>predicted</th><th>achieved</th></tr>")
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>Botany-Bot run {escape(run_name)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>Run {escape(run_name)}: the annotated twin</h1>",
        f"<p>{facts}. Files: <a href=\"annotated_twin.json\">annotated_twin.json</a>, "
        '<a href="leaves.json">leaves.json</a>, <a href="summary.json">summary.json</a>.</p>',
        f"<table>{head}{''.join(rows)}</table>",
        *(_leaf_section(c, link) for c in leaves),
        "</body></html>", ""])

