"""The HTML report parses, holds every section and image, and references nothing outside."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import io
import sys
from html.parser import HTMLParser

import pytest
from matplotlib.figure import Figure

from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.progress import bar_enabled, progress
from forcestate.report import Html, Section, render_report, write_report
from forcestate.simulate import measure, simulate

TRUTH = {"k1": 5.0e4, "k3": 5.0e10, "f_f": 8.0, "b1": 80.0}


@pytest.fixture(scope="module")
def result():
    excitation = modulated_sine(10.0, 100.0, 12, 1000.0)
    sim = simulate(TRUTH, 0.9, excitation.force, excitation.sample_rate)
    recording = measure(sim, resolution=1.0 / 40000.0)
    return identify(recording, mass=0.9, terms=tuple(TRUTH), map_bins=(12, 12))


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.h2, self.images, self.urls, self.scripts, self.stack = [], [], [], 0, []
        self._in_h2 = False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "h2":
            self._in_h2 = True
            self.h2.append("")
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag == "script":
            self.scripts += 1
        for key in ("src", "href", "action", "data", "poster"):
            if attrs.get(key):
                self.urls.append(attrs[key])

    def handle_endtag(self, tag):
        if tag == "h2":
            self._in_h2 = False

    def handle_data(self, data):
        if self._in_h2:
            self.h2[-1] += data


def _parse(text):
    parser = _Collect()
    parser.feed(text)
    parser.close()
    return parser


def _no_external(parser, text):
    for url in parser.urls:
        assert not url.lower().startswith(("http://", "https://", "//")), url
        assert url.startswith(("#", "data:")), url
    assert "<link" not in text.lower()  # no external style sheets
    assert "url(http" not in text.lower()


def test_report_has_every_section_and_image(result, tmp_path):
    extra = Figure()
    extra.add_subplot().plot([0, 1], [0, 1])
    path = write_report(
        tmp_path / "r.html",
        identification=result,
        extra_sections=[
            ("Notes", "plain <text> & more"),
            Section("Table", table=(("a",), [(1.5,)])),
        ],
        figures={"extra": ("an extra figure", extra)},
        interactive=False,
    )
    text = path.read_text(encoding="utf-8")
    parser = _parse(text)
    for heading in (
        "Parameters",
        "Fit statistics",
        "Data, estimation and map",
        "Warnings",
        "Notes",
        "Table",
        "Figures",
    ):
        assert heading in parser.h2
    assert len(parser.images) == 8  # 7 standard figures + 1 extra
    assert all(src.startswith("data:image/png;base64,") for src in parser.images)
    assert "plain &lt;text&gt; &amp; more" in text
    for name in TRUTH:
        assert f"<td>{name}</td>" in text
    assert "N s/m" in text and "N/m<sup>3</sup>" in text
    _no_external(parser, text)


def test_uncertainty_columns_filled_when_present(result):
    import dataclasses

    p = result.model.parameters["k1"]
    with_err = dataclasses.replace(p, stderr=12.5, ci95=(p.value - 25.0, p.value + 25.0))
    model = dataclasses.replace(
        result.model, parameters={**result.model.parameters, "k1": with_err}
    )
    text = render_report(
        identification=dataclasses.replace(result, model=model),
        interactive=False,
        identification_figures=False,
    )
    assert ">12.5<" in text
    assert f"[{p.value - 25.0:.6g}, {p.value + 25.0:.6g}]" in text


def test_interactive_surface_embeds_plotly_once(result, tmp_path):
    pytest.importorskip("plotly")
    from forcestate.plots import display_map

    text = render_report(
        identification=result,
        surfaces={"second": display_map(result)},
        identification_figures=False,
    )
    parser = _parse(text)
    assert "Interactive force-state map" in parser.h2
    assert text.count("plotly.js v") <= 2  # the library banner, once
    assert text.count('class="plotly-graph-div"') == 2
    _no_external(parser, text)


def test_report_without_plotly_says_so(result, monkeypatch):
    monkeypatch.setitem(sys.modules, "plotly", None)
    monkeypatch.setitem(sys.modules, "plotly.graph_objects", None)
    text = render_report(identification=result, identification_figures=False)
    assert "install plotly" in text
    assert "plotly-graph-div" not in text


def test_report_without_identification_and_html_section():
    text = render_report(extra_sections=[Section("Memory", html=Html("<p id='m'>ok</p>"))])
    parser = _parse(text)
    assert parser.h2 == ["Memory"]
    assert "<p id='m'>ok</p>" in text


def test_bad_section_is_an_input_error():
    from forcestate.errors import InputError

    with pytest.raises(InputError):
        render_report(extra_sections=["just a string"])


def test_progress_silent_when_not_a_tty_or_quiet():
    items = [1, 2, 3]
    stream = io.StringIO()
    assert progress(items, stream=stream) is items
    assert stream.getvalue() == ""
    assert not bar_enabled(quiet=True)

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    assert bar_enabled(stream=tty)
    assert list(progress(items, stream=tty, desc="x")) == items
    assert progress(items, stream=tty, quiet=True) is items


def test_cli_identify_writes_report_and_plots(result, tmp_path):
    from forcestate.cli import main

    rec = result.recording
    data = tmp_path / "rec.csv"
    rows = ["time,force,acceleration,displacement"]
    for t, f, a, x in zip(rec.time, rec.force, rec.acceleration, rec.displacement, strict=True):
        rows.append(f"{float(t)!r},{float(f)!r},{float(a)!r},{float(x)!r}")
    data.write_text("\n".join(rows) + "\n")
    code = main(
        [
            "identify",
            str(data),
            "--mass",
            "0.9",
            "--terms",
            "k1,k3,f_f,b1",
            "--bins",
            "12",
            "--report",
            str(tmp_path / "r.html"),
            "--plots",
            str(tmp_path / "figs"),
            "--plot-format",
            "svg",
            "--quiet",
        ]
    )
    assert code == 0
    assert (tmp_path / "r.html").stat().st_size > 10000
    assert (tmp_path / "figs" / "reconstruction.png").exists()
    assert (tmp_path / "figs" / "reconstruction.svg").exists()
