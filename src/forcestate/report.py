"""One self-contained HTML report of an identification, readable offline.

The report holds the parameter table (values, standard errors and 95 % intervals
when the fit estimated them, units), the fit statistics, the estimator and map
summary, the warnings, every figure as an embedded PNG, and optionally
interactive 3-D force-state surfaces drawn with plotly, whose JavaScript is
embedded once, inline.  No file or address outside the HTML is referenced, so
the report opens without a network and can be mailed as one file.  Without
plotly the interactive part is replaced by a note; everything else is the same.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from forcestate.errors import InputError
from forcestate.model import IdentifiedModel
from forcestate.terms import SHAPE_PARAMETERS, TERMS

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 0 auto;
       max-width: 1120px; padding: 1.5em 2em; color: #222; line-height: 1.45; }
h1 { font-size: 1.7em; margin-bottom: 0.2em; }
h2 { font-size: 1.3em; border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.8em; }
h3 { font-size: 1.1em; margin-top: 1.4em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.95em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.7em; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: monospace; }
th { background: #f2f2f2; }
figure { margin: 1.2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.92em; color: #444; margin-top: 0.3em; }
pre { background: #f7f7f7; padding: 0.7em; white-space: pre-wrap; font-size: 0.88em; }
.warning { color: #8a4b00; }
.meta { color: #555; font-size: 0.92em; }
nav ul { columns: 2; font-size: 0.95em; }
"""


class Html(str):
    """Trusted HTML: inserted into the report as is (everything else is escaped)."""


@dataclass(frozen=True)
class Section:
    """An extra part of the report.

    Attributes
    ----------
    heading : str
        Section title.
    text : str or None
        Plain text, shown preformatted (escaped).
    html : str or None
        Trusted HTML, inserted as is.
    table : (sequence of str, sequence of sequences) or None
        Header and rows of a table (cells are escaped; floats get 6 significant digits).
    figures : mapping or None
        Figures of this section, stem -> Figure or (caption, Figure).
    """

    heading: str
    text: str | None = None
    html: str | None = None
    table: tuple[Sequence[str], Sequence[Sequence]] | None = None
    figures: Mapping | None = field(default=None)


def _esc(value) -> str:
    return html.escape(str(value), quote=True)


def _unit(unit: str) -> str:
    """``N s^2/m^2`` -> ``N s<sup>2</sup>/m<sup>2</sup>``."""
    return re.sub(r"\^(-?\d+)", r"<sup>\1</sup>", _esc(unit))


def _num(value, digits: int = 6) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.{digits}g}" if np.isfinite(value) else "—"
    return _esc(value)


def _slug(text: str, used: set) -> str:
    base = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"
    slug, k = base, 2
    while slug in used:
        slug, k = f"{base}-{k}", k + 1
    used.add(slug)
    return slug


def _table(header, rows, numeric=()) -> str:
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for k, cell in enumerate(row):
            if isinstance(cell, Html):
                cells.append(f"<td>{cell}</td>")
            elif k in numeric or isinstance(cell, (float, np.floating, int, np.integer)):
                cells.append(f'<td class="num">{_num(cell)}</td>')
            else:
                cells.append(f"<td>{_esc(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _description(name: str) -> str:
    if name == "mass":
        return "effective mass M"
    if name in TERMS:
        return TERMS[name].description
    if name in SHAPE_PARAMETERS:
        return SHAPE_PARAMETERS[name].description
    return ""


def parameter_rows(model) -> list:
    """Rows of the parameter table: name, value, stderr, 95 % interval, unit, status, meaning."""
    rows = []
    for p in (model.mass, *model.parameters.values()):
        ci = "" if p.ci95 is None else f"[{_num(p.ci95[0])}, {_num(p.ci95[1])}]"
        rows.append(
            (
                p.name,
                Html(f'<span class="num">{_num(p.value)}</span>'),
                Html(_num(p.stderr)) if p.stderr is not None else Html(""),
                Html(_esc(ci)),
                Html(_unit(p.unit)),
                "fixed (given)" if p.fixed else "identified",
                _description(p.name),
            )
        )
    return rows


def _png_figure(caption: str, figure, dpi: int) -> str:
    from forcestate.plots import figure_bytes

    data = base64.b64encode(figure_bytes(figure, "png", dpi=dpi)).decode("ascii")
    alt = _esc(caption or "figure")
    return (
        f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">'
        f"<figcaption>{_esc(caption)}</figcaption></figure>"
    )


def _figures_html(figures: Mapping, dpi: int) -> str:
    parts = []
    for stem, item in figures.items():
        caption, figure = item if isinstance(item, tuple) else (str(stem), item)
        parts.append(_png_figure(caption, figure, dpi))
    return "\n".join(parts)


def plotly_available() -> bool:
    """True when plotly can be imported (the interactive surfaces need it)."""
    try:
        import plotly.graph_objects  # noqa: F401
    except ImportError:
        return False
    return True


def _surface_html(title: str, fmap, include_js: bool) -> str:
    import plotly.graph_objects as go

    from forcestate.plots._style import engineering_scale

    sx, ux = engineering_scale(fmap.displacement_edges, "m")
    sv, uv = engineering_scale(fmap.velocity_edges, "m/s")
    surface = go.Surface(
        x=sx * fmap.displacement_centres,
        y=sv * fmap.velocity_centres,
        z=fmap.mean.T,
        colorscale="Viridis",
        colorbar={"title": {"text": "F_T [N]"}},
        hovertemplate=f"x %{{x:.4g}} {ux}<br>x' %{{y:.4g}} {uv}<br>F_T %{{z:.4g}} N<extra></extra>",
    )
    figure = go.Figure(surface)
    figure.update_layout(
        title={"text": title},
        height=620,
        margin={"l": 0, "r": 0, "t": 40, "b": 0},
        scene={
            "aspectmode": "cube",
            "camera": {"eye": {"x": -1.6, "y": -1.6, "z": 1.1}},
            "xaxis": {"title": {"text": f"displacement x [{ux}]"}},
            "yaxis": {"title": {"text": f"velocity x' [{uv}]"}},
            "zaxis": {"title": {"text": "F_T [N]"}},
        },
    )
    return figure.to_html(
        full_html=False,
        include_plotlyjs=bool(include_js),
        config={"displaylogo": False, "responsive": True},
    )


def _normalise_sections(extra_sections) -> list:
    out = []
    for item in extra_sections or ():
        if isinstance(item, Section):
            out.append(item)
        elif isinstance(item, tuple) and len(item) == 2:
            heading, body = item
            if isinstance(body, Html):
                out.append(Section(str(heading), html=body))
            else:
                out.append(Section(str(heading), text=str(body)))
        else:
            raise InputError("an extra report section must be a Section or a (heading, text) pair")
    return out


def identification_sections(identification, *, prefix: str = "", display=None) -> list:
    """The tables of an identification as report sections.

    Parameters
    ----------
    identification : Identification
        Result of :func:`forcestate.pipeline.identify`.
    prefix : str
        Put in front of every heading (e.g. ``"Fig. 10 joint: "``).
    display : Identification, optional
        What the figures of a streamed ``identification`` are drawn from
        (:func:`forcestate.stream.display.displayed`); the tables stay ``identification``'s.

    Returns
    -------
    list of Section
        Parameters, fit statistics, data and estimation, warnings.
    """
    from forcestate.plots._data import display_map

    f = identification.fit
    states, rec, fmap = identification.states, identification.recording, identification.force_map
    shown = identification if display is None else display
    every = getattr(shown, "sample_every", 1)
    sampled = (
        []
        if every <= 1
        else [
            (
                "figures drawn from",
                f"one sample in {every} for the time histories, trajectory and "
                "reconstruction; the maps from every sample",
            )
        ]
    )
    parts = [
        (
            "Parameters",
            _table(
                ("name", "value", "std. error", "95 % interval", "unit", "status", "meaning"),
                parameter_rows(identification.model),
            )
            + '<p class="meta">Standard errors and intervals are shown when the fit estimated'
            " them; SI units throughout.</p>",
        ),
        (
            "Fit statistics",
            _table(
                ("statistic", "value"),
                [
                    ("fitted on", f"{f.n_used} {f.on}"),
                    ("excluded", f.n_excluded),
                    (Html("RMS residual [N]"), float(f.rms_residual)),
                    (Html("R<sup>2</sup>"), float(f.r2)),
                    ("normalised residual (RMS residual / RMS F_T)", float(f.normalised_residual)),
                    ("condition number of the scaled design", float(f.condition_number)),
                ],
            ),
        ),
        (
            "Data, estimation and map",
            _table(
                ("item", "value"),
                [
                    ("recording", getattr(rec, "source", "") or ""),
                    ("samples", rec.n_samples),
                    ("sample rate [Hz]", float(rec.sample_rate)),
                    ("duration [s]", float(rec.n_samples / rec.sample_rate)),
                    ("state estimator", states.estimator),
                    ("channels used", ", ".join(states.channels)),
                    ("start-up samples left out", states.settle_samples),
                    ("force-state map (fit)", fmap.summary()),
                    (
                        "force-state map (figures, all settled samples)",
                        display_map(shown).summary(),
                    ),
                    *sampled,
                    ("terms", ", ".join(identification.model.terms)),
                ],
            ),
        ),
    ]
    if identification.warnings:
        items = "".join(f'<li class="warning">{_esc(w)}</li>' for w in identification.warnings)
        parts.append(("Warnings", f"<ul>{items}</ul>"))
    else:
        parts.append(("Warnings", "<p>None.</p>"))
    return [Section(prefix + heading, html=Html(content)) for heading, content in parts]


def render_report(
    *,
    identification=None,
    title: str = "Force-state identification report",
    extra_sections: Iterable = (),
    figures: Mapping | None = None,
    surfaces: Mapping | None = None,
    interactive: bool = True,
    identification_figures: bool = True,
    dpi: int = 100,
    intro: str | None = None,
    display=None,
) -> str:
    """The report as one HTML string (see :func:`write_report`)."""
    extra = _normalise_sections(extra_sections)
    if identification is not None:
        extra = identification_sections(identification, display=display) + extra
    shown = identification if display is None else display
    sections = [(section.heading, _section_html(section, dpi)) for section in extra]
    all_figures = dict(figures or {})
    if identification is not None and identification_figures:
        from forcestate.plots import identification_figures as make_figures

        for stem, item in make_figures(shown).items():
            all_figures.setdefault(stem, item)
        if "boucwen" in identification.model.terms:
            all_figures.setdefault("hysteresis", hysteresis_item(shown))
    if all_figures:
        sections.append(("Figures", _figures_html(all_figures, dpi)))
    maps = dict(surfaces or {})
    if identification is not None:
        from forcestate.plots._data import display_map

        maps.setdefault("Force-state map of this identification", display_map(shown))
    if maps and interactive:
        sections.append(("Interactive force-state map", _surfaces_html(maps)))
    return _page(title, intro, sections)


def _section_html(section: Section, dpi: int) -> str:
    """The body of one section: its text, trusted HTML, table and figures, in that order."""
    body = []
    if section.text is not None:
        body.append(f"<pre>{_esc(section.text)}</pre>")
    if section.html is not None:
        body.append(str(section.html))
    if section.table is not None:
        header, rows = section.table
        body.append(_table(header, rows))
    if section.figures:
        body.append(_figures_html(section.figures, dpi))
    return "\n".join(body)


def _surfaces_html(maps: Mapping) -> str:
    """The rotatable 3-D surfaces of the maps (plotly), or a note on how to get them."""
    if not plotly_available():
        return (
            "<p>Not included: install plotly (<code>pip install forcestate[report]"
            "</code>) for rotatable 3-D surfaces.</p>"
        )
    blocks = [
        _surface_html(name, fmap, include_js=(k == 0))
        for k, (name, fmap) in enumerate(maps.items())
    ]
    note = (
        '<p class="meta">Drag to rotate, scroll to zoom; gaps are holes of the map '
        "(too few samples), never filled.</p>"
    )
    return note + "\n".join(blocks)


def _page(title: str, intro: str | None, sections: list[tuple[str, str]]) -> str:
    """The whole page: title, provenance line, intro, table of contents and the sections."""
    from forcestate import __version__

    used: set = set()
    slugs = [_slug(heading, used) for heading, _ in sections]
    toc = "".join(
        f'<li><a href="#{s}">{_esc(h)}</a></li>' for s, (h, _) in zip(slugs, sections, strict=True)
    )
    body = "\n".join(
        f'<section id="{s}"><h2>{_esc(h)}</h2>\n{content}</section>'
        for s, (h, content) in zip(slugs, sections, strict=True)
    )
    intro_html = f"<p>{_esc(intro)}</p>" if intro else ""
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_esc(title)}</title><style>{_CSS}</style></head><body>\n"
        f"<h1>{_esc(title)}</h1>"
        f'<p class="meta">Written by forcestate {_esc(__version__)}; force-state mapping '
        "after Crawley &amp; O'Donnell (AIAA J., 1987).</p>"
        f"{intro_html}<nav><ul>{toc}</ul></nav>\n{body}\n</body></html>\n"
    )


def hysteresis_item(identification) -> tuple:
    """(caption, Figure) of the ``boucwen`` term: loops and amplitude dependence.

    The measured hysteretic force is F - M x'' minus the model's other terms, on the
    samples of the fit.
    """
    from forcestate.plots.memory import hysteresis_figure

    model, states, used = identification.model, identification.states, identification.used
    values = model.values()
    others = {n: v for n, v in values.items() if n != "boucwen"}
    rest = IdentifiedModel(model.mass, {n: model.parameters[n] for n in others}, ())
    measured = identification.transmitted_force - rest.transmitted_force(
        states.displacement, states.velocity, states.sample_rate
    )
    figure = hysteresis_figure(values, states.displacement[used], measured[used])
    caption = (
        "Hysteresis loops of the identified Bouc-Wen term at four amplitudes over the "
        "measured hysteretic force, and the loops' equivalent and loss stiffness against "
        "amplitude."
    )
    return caption, figure


def write_report(
    path,
    *,
    identification=None,
    title: str = "Force-state identification report",
    extra_sections: Iterable = (),
    figures: Mapping | None = None,
    surfaces: Mapping | None = None,
    interactive: bool = True,
    identification_figures: bool = True,
    dpi: int = 100,
    intro: str | None = None,
    display=None,
):
    """Write one self-contained HTML report, atomically.

    Parameters
    ----------
    path : path
        Output ``.html`` file; its folder must exist.
    identification : Identification, optional
        Result of :func:`forcestate.pipeline.identify`: gives the parameter table,
        fit statistics, estimation summary, warnings, the standard figures and an
        interactive surface of its map.
    title : str
        Report title.
    extra_sections : iterable of Section or (heading, text) pairs
        More sections, after the identification's tables.
    figures : mapping, optional
        More figures, stem -> Figure or (caption, Figure), shown before the
        identification's own figures.
    surfaces : mapping of str to ForceStateMap, optional
        More interactive surfaces, by title.
    interactive : bool
        Include the interactive plotly surfaces (when plotly is installed).
    identification_figures : bool
        Include the standard figures of ``identification``.
    dpi : int
        Resolution of the embedded PNGs.
    intro : str, optional
        A paragraph under the title.
    display : Identification, optional
        What the figures of a streamed ``identification`` (no per-sample states) are
        drawn from: :func:`forcestate.stream.display.displayed`.  The tables, statistics
        and warnings are ``identification``'s.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    from forcestate.io.atomic import atomic_write_text

    text = render_report(
        identification=identification,
        title=title,
        extra_sections=extra_sections,
        figures=figures,
        surfaces=surfaces,
        interactive=interactive,
        identification_figures=identification_figures,
        dpi=dpi,
        intro=intro,
        display=display,
    )
    return atomic_write_text(path, text)
