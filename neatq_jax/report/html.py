"""``index.html``: a :class:`~.document.Document` as one static page."""

from __future__ import annotations

from html import escape

from neatq_jax.report.document import Document, Table

STYLE = """
body { font-family: sans-serif; max-width: 1000px; margin: 2em auto; padding: 0 1em;
       color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f2f2f2; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; }
code { background: #f6f6f6; }
"""


def table_html(table: Table) -> list[str]:
    """The HTML lines of one table (title above, note below)."""
    out = [f"<h3>{escape(table.title)}</h3>"] if table.title else []
    out.append("<table><thead><tr>" + "".join(
        f"<th>{escape(h)}</th>" for h in table.header) + "</tr></thead><tbody>")
    out += ["<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>"
            for row in table.rows]
    out.append("</tbody></table>")
    if table.note:
        out.append(f"<p>{escape(table.note)}</p>")
    return out


def render(doc: Document) -> str:
    """The whole report as an HTML page that shows the figures in place."""
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{escape(doc.title)}</title><style>{STYLE}</style></head><body>",
           f"<h1>{escape(doc.title)}</h1>", f"<p>{escape(doc.intro)}</p>"]
    for section in doc.sections:
        out.append(f"<h2>{escape(section.title)}</h2>")
        if section.text:
            out.append(f"<p>{escape(section.text)}</p>")
        for table in section.tables:
            out += table_html(table)
        if section.links:
            out.append("<ul>" + "".join(
                f'<li><a href="{escape(href)}">{escape(label)}</a></li>'
                for label, href in section.links) + "</ul>")
        for fig in section.figures:
            src = escape(fig.file)
            out.append(f'<figure><img src="{src}" alt="{src}">'
                       f"<figcaption><code>{escape(fig.file)}</code>: "
                       f"{escape(fig.caption)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"
