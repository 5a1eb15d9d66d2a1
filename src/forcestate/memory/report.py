"""Figure and self-contained HTML report of a memory analysis."""

from __future__ import annotations

import numpy as np


def memory_figure(analysis):
    """k_eff, b_eff against frequency and amplitude with 2-sigma bars (and the memory model)."""
    from forcestate.plots.memory import effective_properties

    tests = analysis.tests
    curves = []
    model = analysis.linear_memory
    if model is not None and analysis.kind == "linear":
        freqs = [t.frequency_hz for t in tests]
        grid = np.geomspace(min(freqs) / 2.0, max(freqs) * 2.0, 200)
        k, b = model.effective(grid)
        curves.append(
            {"label": "joint linear memory model", "frequency": grid, "k_eff": k, "b_eff": b}
        )
    return effective_properties(
        [t.frequency_hz for t in tests],
        [t.amplitude for t in tests],
        [t.k_eff for t in tests],
        [t.b_eff for t in tests],
        k_eff_stderr=[t.k_eff_stderr for t in tests],
        b_eff_stderr=[t.b_eff_stderr for t in tests],
        model_curves=curves,
    )


def memory_report_html(analysis, *, dpi: int = 110) -> str:
    """A self-contained HTML page: the summary table and the effective-property figure."""
    import base64
    import html

    from forcestate.plots import figure_bytes

    png = base64.b64encode(figure_bytes(memory_figure(analysis), "png", dpi=dpi)).decode("ascii")
    return (
        '<!DOCTYPE html>\n<html><head><meta charset="utf-8">'
        "<title>forcestate memory analysis</title></head><body>\n"
        f"<h1>Memory analysis: {html.escape(analysis.kind)}</h1>\n"
        f"<pre>{html.escape(analysis.summary())}</pre>\n"
        f'<figure><img alt="effective stiffness and damping" src="data:image/png;base64,{png}">'
        "<figcaption>Effective stiffness and damping of each test, 2-sigma bars.</figcaption>"
        "</figure>\n</body></html>\n"
    )
