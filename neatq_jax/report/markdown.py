"""``report.md``: a :class:`~.document.Document` as GitHub-flavoured Markdown."""

from __future__ import annotations

from neatq_jax.report.document import Document, Table


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table_markdown(table: Table) -> list[str]:
    """The lines of one Markdown table (title and note as plain paragraphs)."""
    lines = [f"**{table.title}**", ""] if table.title else []
    lines.append("| " + " | ".join(_cell(h) for h in table.header) + " |")
    lines.append("|" + "---|" * len(table.header))
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in table.rows]
    if table.note:
        lines += ["", table.note]
    return [*lines, ""]


def render(doc: Document) -> str:
    """The whole report as Markdown text, figures as relative image links."""
    lines = [f"# {doc.title}", "", doc.intro, ""]
    for section in doc.sections:
        lines += [f"## {section.title}", ""]
        if section.text:
            lines += [section.text, ""]
        for table in section.tables:
            lines += table_markdown(table)
        for label, href in section.links:
            lines += [f"- [{label}]({href})"]
        if section.links:
            lines.append("")
        for fig in section.figures:
            lines += [f"![{fig.file}]({fig.file})", "",
                      f"*{fig.file}*: {fig.caption}", ""]
    return "\n".join(lines).rstrip() + "\n"
