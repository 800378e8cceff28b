"""``report.html``: the report's markdown as one self-contained HTML file.

The report is lazyrl's own markdown (headings, paragraphs, bullet lists, pipe tables,
images, ``code`` and ``**bold**``), so a small converter of that subset does the job; the
plots are read from the run folders and inlined as base64 ``data:`` URIs, so the file can
be mailed or opened anywhere on its own. Every piece of text is HTML-escaped; an image
path that leaves the report's folder or is not a PNG is not read (it is shown as its
alternative text).
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto;
       padding: 0 1rem; line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: left;
         vertical-align: top; }
th { background: #f3f3f3; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.5rem 0; }
code { background: #f5f5f5; padding: 0 0.2rem; }
"""


def _inline(text: str) -> str:
    """Escape, then ``code`` and ``**bold**``."""
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


def _image(alt: str, src: str, base: Path) -> str:
    path = (base / src).resolve()
    root = base.resolve()
    if path.suffix.lower() == ".png" and path.is_file() and root in path.parents:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'
    return f"<p><em>[{html.escape(alt)}: image not found]</em></p>"


def _row(line: str) -> list[str]:
    cells = re.split(r"(?<!\\)\|", line.strip().strip("|"))
    return [c.strip().replace("\\|", "|") for c in cells]


def report_html(markdown: str, base: Path) -> str:
    """The markdown of a lazyrl report as a self-contained HTML page.

    Parameters
    ----------
    markdown : str
        The report's text (``report.md``).
    base : Path
        The report's folder: image paths are relative to it and must stay inside it.
    """
    lines = markdown.splitlines()
    body: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        heading = re.match(r"(#{1,6}) (.*)", line)
        image = re.fullmatch(r"!\[([^\]]*)\]\(([^)]+)\)", line.strip())
        if heading:
            n = len(heading.group(1))
            body.append(f"<h{n}>{_inline(heading.group(2))}</h{n}>")
            i += 1
        elif image:
            body.append(_image(image.group(1), image.group(2), base))
            i += 1
        elif line.lstrip().startswith("|"):
            block = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                block.append(lines[i])
                i += 1
            rows = [_row(b) for b in block if not re.fullmatch(r"\|?[\s|:-]+\|?", b.strip())]
            head, rest = rows[0], rows[1:]
            body.append("<table><thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head)
                        + "</tr></thead><tbody>" + "".join(
                            "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                            for r in rest) + "</tbody></table>")
        elif re.match(r"\s*[-*] ", line):
            items = []
            while i < len(lines) and re.match(r"\s*[-*] ", lines[i]):
                items.append(re.sub(r"^\s*[-*] ", "", lines[i]))
                i += 1
            body.append("<ul>" + "".join(f"<li>{_inline(t)}</li>" for t in items) + "</ul>")
        else:
            para, i = [line], i + 1  # a paragraph holds at least its first line
            while i < len(lines) and lines[i].strip() and not re.match(
                    r"(#{1,6} |\s*\||\s*[-*] |!\[)", lines[i]):
                para.append(lines[i])
                i += 1
            body.append(f"<p>{_inline(' '.join(para))}</p>")
    title = next((re.sub(r"^#+ ", "", x) for x in lines if x.startswith("# ")), "lazyrl report")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")


__all__ = ["report_html"]
