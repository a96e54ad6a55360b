"""The report as LaTeX: `tables.tex`, a fragment of booktabs tables (needs `booktabs` and
`graphicx`), and `main.tex`, a standalone document that `\\input{}`s it and compiles with pdflatex.
"""

from __future__ import annotations

from mjpbench.report import paper_reference as paper
from mjpbench.report.document import Report
from mjpbench.report.table import Table

_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
    # The few non-ASCII characters our own text uses; anything else (e.g. in an error message)
    # becomes "?" so pdflatex never stops on an unknown character.
    "±": r"$\pm$",
    "Δ": r"$\Delta$",
    "√": r"$\surd$",
    "·": r"$\cdot$",
    "×": r"$\times$",
    "–": "--",
    "—": "---",
    "…": r"\ldots{}",
    "→": r"$\rightarrow$",
    "§": r"\S{}",
    "≥": r"$\geq$",
    "≤": r"$\leq$",
}


def latex_escape(text: str) -> str:
    """Plain text as LaTeX text: specials escaped, unknown non-ASCII replaced by '?'.

    >>> latex_escape("ratio_realized_voxels 50%")
    'ratio\\\\_realized\\\\_voxels 50\\\\%'
    """
    out = []
    for ch in " ".join(text.split()):
        if ch in _SPECIAL:
            out.append(_SPECIAL[ch])
        elif ord(ch) < 128:
            out.append(ch)
        else:
            out.append("?")
    return "".join(out)


def latex_table(table: Table) -> str:
    """One table environment: caption, label, booktabs rules, a rule before each block (where the
    paper's rows start), notes in small print below."""
    spec = " ".join("l" if c.kind == "text" else "r" for c in table.columns)
    if table.key == "failed":
        spec = spec[:-1] + "p{7cm}"  # the error column wraps
    rows = table.formatted(pm="±", missing="–")
    lines = [
        r"\begin{table}[htbp]",
        r"\centering",
        r"\caption{" + latex_escape(f"{table.title}. {table.caption}") + "}",
        r"\label{tab:mjpbench-" + table.key + "}",
        r"\resizebox{\linewidth}{!}{%",
        r"\begin{tabular}{" + spec + "}",
        r"\toprule",
        " & ".join(c.latex for c in table.columns) + r" \\",
        r"\midrule",
    ]
    for i, row in enumerate(rows):
        if i in table.blocks:
            lines.append(r"\midrule")
        lines.append(" & ".join(latex_escape(cell) for cell in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}"]
    if table.notes:
        lines.append(r"\par\smallskip{\footnotesize")
        lines += [latex_escape(n) + r"\par" for n in table.notes]
        lines.append("}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def render_latex(report: Report) -> str:
    """`tables.tex`: every table of the report, the omissions and the paper's ratio statements."""
    parts = [
        "% mjpbench report: tables computed from the results store rows"
        + (f" (rows marked '{paper.PAPER_SOURCE}' cite the paper)." if report.with_paper else ".") + "\n"
        "% Needs \\usepackage{booktabs} and \\usepackage{graphicx}; main.tex wraps it as a document.\n"
    ]
    parts += [latex_table(t) for t in report.tables]
    if report.paper_statements:
        parts.append(r"\paragraph{" + latex_escape("Cropping-ratio ablation, " + paper.PAPER_SOURCE) + "}\n"
                     + " ".join(latex_escape(s) for s in report.paper_statements) + "\n")
    if report.omitted:
        parts.append(r"\paragraph{Omitted}" + "\n" + " ".join(latex_escape(n) for n in report.omitted) + "\n")
    if report.failed is not None:
        parts.append(latex_table(report.failed))
    return "\n".join(parts)


def render_main(tables_name: str = "tables") -> str:
    """A standalone landscape document that inputs the tables fragment."""
    return "\n".join([
        r"\documentclass{article}",
        r"\usepackage[T1]{fontenc}",
        r"\usepackage[landscape,margin=1.5cm]{geometry}",
        r"\usepackage{booktabs}",
        r"\usepackage{graphicx}",
        r"\begin{document}",
        r"\input{" + tables_name + "}",
        r"\end{document}",
        "",
    ])
