"""``tables.tex``: the paper's tables of a results folder in LaTeX (``devigrasp report DIR --latex``).

The same tables as ``table.md`` (``report.table_blocks``), laid out as the paper's: the levels
table as its Table 2 (a column group of AES, ASTS, AS-L1 and SR per level), the ablation as
its Table 3 (a row per student variant), the terrains as its Table 4 (a ``\\multirow`` per
policy over its terrains), the moving-table cells as its Table 5 (SR, OSSR and ASTS per
level). booktabs rules; the best value of each column in bold; each SR followed by its 95 %
Wilson interval, ``70.0 {\\scriptsize [52--83]}``. The file needs
``\\usepackage{booktabs}`` and ``\\usepackage{multirow}``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from .report import _TERRAIN_NAMES, ABLATION_ROWS, BEST_IN_BOLD, METRICS, Block, _cells, _interval, table_blocks
from .spec import objects_label

_HEAD = {"AES": r"\textbf{AES} $\downarrow$", "ASTS": r"\textbf{ASTS} $\downarrow$",
         "AS_L1": r"\textbf{AS-L1} $\downarrow$", "SR": r"\textbf{SR (\%)} $\uparrow$"}
_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
            "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "–": "--"}


def tex(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (an en dash as ``--``)."""
    return "".join(_SPECIAL.get(c, c) for c in str(text))


def _bold(s: str) -> str:
    return rf"\textbf{{{s}}}"


def _tex_interval(row: Mapping[str, Any] | None) -> str:
    got = _interval(row, dash="--")
    return rf" {{\scriptsize {got[1:]}}}" if got else ""


def _label(*parts: str) -> str:
    return "tab:" + "-".join(re.sub(r"[^A-Za-z0-9]+", "-", p).strip("-") for p in parts)


def _body(b: Block) -> list[list[str]]:
    """Each row's value cells, formatted (``--`` for a cell not run)."""
    cols, metrics = b.columns()
    body = _cells(cols, metrics, _bold, _tex_interval)
    return [[body[j][i].replace("–", "--") for j in range(len(cols))] for i in range(len(b.keys))]


def _row(cells: Sequence[str]) -> str:
    return " & ".join(cells) + r" \\"


def _table(env: str, colsep: str, spec: str, head: list[str], body: list[str], caption: str,
           label: str) -> list[str]:
    """A booktabs table in ``env`` (``table`` or ``table*``): header lines, a rule, the body."""
    return ([rf"\begin{{{env}}}[t]", r"\centering", r"\footnotesize", rf"\setlength{{\tabcolsep}}{{{colsep}}}",
             rf"\begin{{tabular}}{{{spec}}}", r"\toprule", *head, r"\midrule", *body, r"\bottomrule",
             r"\end{tabular}", rf"\caption{{{caption}}}", rf"\label{{{label}}}", rf"\end{{{env}}}"])


def _levels(b: Block, episodes: str) -> list[str]:
    n = len(b.groups)
    head = [r"\multirow{2}{*}{\textbf{Model}}"] + [rf"\multicolumn{{4}}{{c}}{{\textbf{{{tex(lvl.capitalize())}}}}}"
                                                   for lvl in b.groups]
    rules = " ".join(rf"\cmidrule(lr){{{2 + 4 * g}-{5 + 4 * g}}}" for g in range(n))
    where = f"{tex(b.terrain)} terrain, {tex(objects_label(b.objects))} objects"
    return _table("table*", "2pt", rf"@{{}}l*{{{4 * n}}}{{c}}@{{}}",
                  [_row(head), rules, _row([""] + [_HEAD[m] for _ in b.groups for m, _, _ in METRICS])],
                  [_row([tex(p)] + cells) for (p,), cells in zip(b.keys, _body(b))],
                  f"Results under visual degradation, {where}. AES and ASTS in high-level steps, "
                  r"AS-L1 on normalized actions, SR in percent with its 95\,\% Wilson interval; pooled over "
                  f"seeds ({episodes} episodes per cell). " + BEST_IN_BOLD,
                  _label("levels", b.terrain, objects_label(b.objects)))


def _terrains(b: Block) -> list[str]:
    lines: list[str] = []
    body = _body(b)
    policies = list(dict.fromkeys(p for p, _ in b.keys))
    for k, policy in enumerate(policies):
        rows = [(t, cells) for (p, t), cells in zip(b.keys, body) if p == policy]
        if k:
            lines.append(r"\midrule")
        for i, (terrain, cells) in enumerate(rows):
            name = (rf"\multirow{{{len(rows)}}}{{*}}{{{tex(policy)}}}" if len(rows) > 1 else tex(policy)) if i == 0 else ""
            lines.append(_row([name, tex(_TERRAIN_NAMES.get(terrain, terrain))] + cells))
    return _table("table", "2.3pt", "@{}llcccc@{}",
                  [_row([r"\textbf{Model}", r"\textbf{Terrain}"] + [_HEAD[m] for m, _, _ in METRICS])], lines,
                  f"Terrains under the {tex(b.level.capitalize())} visual degradation, "
                  f"{tex(objects_label(b.objects))} objects. " + BEST_IN_BOLD,
                  _label("terrains", b.level, objects_label(b.objects)))


def _ablation(b: Block) -> list[str]:
    return _table("table", "3pt", "@{}lcccc@{}", [_row([r"\textbf{Setting}"] + [_HEAD[m] for m, _, _ in METRICS])],
                  [_row([tex(ABLATION_ROWS.get(p, p))] + cells) for (p,), cells in zip(b.keys, _body(b))],
                  f"Ablation under the {tex(b.level.capitalize())} visual degradation, "
                  f"{tex(b.terrain)} terrain, {tex(objects_label(b.objects))} objects. " + BEST_IN_BOLD,
                  _label("ablation", b.level, b.terrain, objects_label(b.objects)))


_MOTION_METRICS = (("SR", 1, max), ("OSSR", 1, max), ("ASTS", 1, min))
_MOTION_HEAD = {"SR": r"\textbf{SR} $\uparrow$", "OSSR": r"\textbf{OSSR} $\uparrow$",
                "ASTS": r"\textbf{ASTS} $\downarrow$"}


def _motions(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The paper's Table 5 for the moving-table cells, per (terrain, objects), as
    ``report.motion_section`` lays it out: a row per (policy, motion), static rows first for
    reference, per level SR with its interval, OSSR and ASTS."""
    motion = lambda r: r.get("motion", "static")  # noqa: E731
    lines: list[str] = []
    for terrain, objects in dict.fromkeys((r["terrain"], r["objects"]) for r in rows if motion(r) != "static"):
        here = [r for r in rows if (r["terrain"], r["objects"]) == (terrain, objects)]
        pols = list(dict.fromkeys(r["policy"] for r in here if motion(r) != "static"))
        levels = list(dict.fromkeys(r["level"] for r in here if motion(r) != "static"))
        motions = sorted(dict.fromkeys(map(motion, here)), key=lambda m: m != "static")
        by = {(r["policy"], r["level"], motion(r)): r for r in here}
        keys = [(p, m) for p in pols for m in motions if any((p, lvl, m) in by for lvl in levels)]
        metrics = [x for _ in levels for x in _MOTION_METRICS]
        cols = [[by.get((p, lvl, m)) for p, m in keys] for lvl in levels for _ in _MOTION_METRICS]
        body = _cells(cols, metrics, _bold, _tex_interval)
        n = len(levels)
        head = [r"\multirow{2}{*}{\textbf{Model}}", r"\multirow{2}{*}{\textbf{Motion}}"] + [
            rf"\multicolumn{{3}}{{c}}{{\textbf{{{tex(lvl.capitalize())}}}}}" for lvl in levels]
        table_body: list[str] = []
        for i, (p, m) in enumerate(keys):
            if i and p != keys[i - 1][0]:
                table_body.append(r"\midrule")
            table_body.append(_row([tex(p) if i == 0 or p != keys[i - 1][0] else "", tex(m)]
                                   + [body[j][i].replace("–", "--") for j in range(len(cols))]))
        lines += _table("table", "2.3pt", rf"@{{}}ll*{{{3 * n}}}{{c}}@{{}}",
                        [_row(head), " ".join(rf"\cmidrule(lr){{{3 + 3 * g}-{5 + 3 * g}}}" for g in range(n)),
                         _row(["", ""] + [_MOTION_HEAD[m] for _ in levels for m, _, _ in _MOTION_METRICS])],
                        table_body,
                        f"Moving tables (DQ-Bench motions), {tex(terrain)} terrain, "
                        f"{tex(objects_label(objects))} objects: SR and OSSR in percent. Best per column in bold.",
                        _label("motions", terrain, objects_label(objects))) + [""]
    return lines


def render_latex(rows: Sequence[Mapping[str, Any]]) -> str:
    """``tables.tex`` from summary rows: one table per ``report.table_blocks`` block, then
    the moving-table cells' Table 5."""
    out = [r"% DeViGrasp-Bench tables (devigrasp report DIR --latex); needs \usepackage{booktabs,multirow}.", ""]
    for b in table_blocks(rows):
        if b.kind == "levels":
            counts = sorted({c["episodes"] for row in b.cells for c in row if c})
            out += _levels(b, ", ".join(map(str, counts)))
        elif b.kind == "terrains":
            out += _terrains(b)
        else:
            out += _ablation(b)
        out.append("")
    out += _motions(rows)
    return "\n".join(out).rstrip() + "\n"
