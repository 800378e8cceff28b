"""report.html: lazyrl's report markdown as one self-contained, escaped HTML page."""

from __future__ import annotations

import base64

from lazyrl.experiments.report_html import report_html


def test_the_subset_of_markdown_the_report_uses(tmp_path):
    png = tmp_path / "a.png"
    png.write_bytes(b"\x89PNG fake")
    (tmp_path.parent / "outside.png").write_bytes(b"\x89PNG")
    md = "\n".join([
        "# Title <script>", "", "- one `code`", "- two **bold**", "",
        "A paragraph that", "goes on.", "", "![plot](a.png)", "![far](../outside.png)",
        "", "| a | b \\| c |", "|---|---|", "| 1 <b> | x |", "", "![text that is not an image",
    ])
    page = report_html(md, tmp_path)
    assert "<h1>Title &lt;script&gt;</h1>" in page and "<script>" not in page
    assert "<ul><li>one <code>code</code></li><li>two <strong>bold</strong></li></ul>" in page
    assert "<p>A paragraph that goes on.</p>" in page
    assert f'src="data:image/png;base64,{base64.b64encode(png.read_bytes()).decode()}"' in page
    assert "[far: image not found]" in page  # a path out of the report's folder is not read
    assert "<th>a</th><th>b | c</th>" in page and "<td>1 &lt;b&gt;</td>" in page
    assert "<p>![text that is not an image</p>" in page
