"""A small report document: sections of text, tables and figures, written as index.html + index.md
+ results.json into a folder. Used by `fmplan demo`; every number shown is one stored in results.json."""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from train.io.data import atomic_write_text, write_json


@dataclass
class Section:
    title: str
    text: str = ""
    tables: list[tuple[list[str], list[list[Any]]]] = field(default_factory=list)  # (header, rows)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (file name in the folder, caption)


@dataclass
class ReportDoc:
    title: str
    sections: list[Section] = field(default_factory=list)
    results: dict[str, Any] = field(default_factory=dict)

    def add(self, section: Section) -> Section:
        self.sections.append(section)
        return section

    def write(self, folder: str | Path) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / "results.json", self.results)
        atomic_write_text(folder / "index.md", self.markdown())
        atomic_write_text(folder / "index.html", self.html())
        return folder / "index.html"

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for s in self.sections:
            out += [f"## {s.title}", ""]
            if s.text:
                out += [s.text, ""]
            for header, rows in s.tables:
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "---|" * len(header))
                out += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
                out.append("")
            for name, caption in s.figures:
                out += [f"![{caption}]({name})", "", f"*{caption}*", ""]
        return "\n".join(out)

    def html(self) -> str:
        e = html.escape
        body = [f"<h1>{e(self.title)}</h1>"]
        for s in self.sections:
            body.append(f"<h2>{e(s.title)}</h2>")
            if s.text:
                body += [f"<p>{e(p)}</p>" for p in s.text.split("\n\n")]
            for header, rows in s.tables:
                body.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in header) + "</tr>")
                body += ["<tr>" + "".join(f"<td>{e(_fmt(v))}</td>" for v in row) + "</tr>" for row in rows]
                body.append("</table>")
            for name, caption in s.figures:
                body.append(f'<figure><img src="{e(name)}" alt="{e(caption)}" style="max-width:640px">'
                            f"<figcaption>{e(caption)}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:900px;margin:2em auto;line-height:1.4}"
                 "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}")
        return (f"<!doctype html><html><head><meta charset='utf-8'><title>{e(self.title)}</title>"
                f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
