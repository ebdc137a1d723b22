"""The pages' Jinja2 templates (web/templates/), through FastAPI's `Jinja2Templates`.

Autoescaping is on: every value a template prints is HTML-escaped unless it is
`Markup`. The only Markup is what we generate from escaped data: `fmt`'s and
`show`'s cells (both escape), the condition and comparison tables of
analysis.html (they escape every name), and matplotlib's SVG plots
(web/trialfiles.py). No template uses `|safe`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jinja2
from fastapi import Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates
from markupsafe import Markup, escape

from analysis.html import comparison_table, condition_table, fmt
from analysis.labels import show

TEMPLATES = Path(__file__).resolve().parent / "templates"


def fmt_cell(v: Any, nd: int = 2) -> Markup:
    """A value for a cell: escaped, rounded, "–" when it does not apply."""
    return Markup(fmt(v, nd))


def show_cell(v: Any, key: str) -> Markup:
    """A field's value as people read it (analysis/labels.py): escaped, "-" when missing."""
    return Markup(escape(show(key, v)))


def conditions_html(rep: dict[str, Any]) -> Markup:
    return Markup(condition_table(rep))


def comparisons_html(rep: dict[str, Any]) -> Markup:
    return Markup(comparison_table(rep))


def environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATES),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(fmt=fmt_cell, show=show_cell, condition_table=conditions_html)
    env.filters["comparison_table"] = comparisons_html
    return env


templates = Jinja2Templates(env=environment())


def render(request: Request, name: str, title: str, data: dict[str, Any]) -> HTMLResponse:
    """The page from template `name` with `data`, titled `title`."""
    return templates.TemplateResponse(request, name, {"title": title, **data})
