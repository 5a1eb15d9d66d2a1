"""The term selection in memory against the same selection from per-chunk statistics.

On one record (default the user path's 1e6-sample .npz, mass 0.9 kg given), the rows of
the in-memory ``terms="auto"`` selection are taken once (the pipeline's FitData), then
:func:`forcestate.fit.auto_terms.select_on_rows` and
:func:`forcestate.fit.selection_stats.select_from_chunks` (``--chunk-size`` samples a
chunk, default 262144) run on them: CPU seconds (process time) and the peak of the
numpy/Python allocations during each call (tracemalloc), the chosen terms and the
largest relative difference of the JSON numbers (cv_gain, 1 - a ratio, and delta_bic, a
difference of two BIC values, apart: compared absolutely).  ``--library shape-free``
(default) or ``default`` (x_db, v_s searched, one pass over the chunks per value)::

    python benchmarks/selection_stats.py [--record PATH] [--library default]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc


def _numbers(document, path=""):
    if isinstance(document, dict):
        for key, value in document.items():
            yield from _numbers(value, f"{path}/{key}")
    elif isinstance(document, (list, tuple)):
        for i, value in enumerate(document):
            yield from _numbers(value, f"{path}/{i}")
    elif isinstance(document, float):
        yield path, document


def _measured(call):
    tracemalloc.start()
    start = time.process_time()
    out = call()
    cpu = time.process_time() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out, cpu, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", default="/tmp/forcestate-user-path/rec1000000.npz")
    parser.add_argument("--chunk-size", type=int, default=262144)
    parser.add_argument("--library", choices=("shape-free", "default"), default="shape-free")
    args = parser.parse_args()

    import forcestate.pipeline as pipeline
    from forcestate.fit.auto_terms import select_on_rows
    from forcestate.fit.problem import shape_ranges
    from forcestate.fit.selection import DEFAULT_LIBRARY, stick_velocity_scale
    from forcestate.fit.selection_stats import SelectionChunk, select_from_chunks
    from forcestate.io.readers import read_recording
    from forcestate.terms import get_term

    library = DEFAULT_LIBRARY
    if args.library == "shape-free":
        library = tuple(n for n in DEFAULT_LIBRARY if not get_term(n).shape)
    captured = {}
    original = pipeline.select_on_rows

    def spy(data, ranges, **options):
        captured.update(data=data, options=options)
        return original(data, ranges, **options)

    pipeline.select_on_rows = spy
    try:
        pipeline.identify(read_recording(args.record), mass=0.9, terms="auto")
    finally:
        pipeline.select_on_rows = original
    data, options = captured["data"], {**captured["options"], "library": library}
    states, n = data.states, data.target.size
    ranges = shape_ranges(data, library, options["shape"])
    mass_force = options["mass_uncertainty"] * options["fixed_mass"] * states.acceleration
    scale = stick_velocity_scale(states.velocity, data.used, states.velocity_std)

    def chunks():
        for a in range(0, n, args.chunk_size):
            b = min(a + args.chunk_size, n)
            yield SelectionChunk(
                a,
                states.displacement[a:b],
                states.velocity[a:b],
                data.target[a:b],
                data.used[a:b],
                None,
                mass_force[a:b],
            )

    memory, cpu_m, peak_m = _measured(lambda: select_on_rows(data, ranges, **options))
    streamed, cpu_s, peak_s = _measured(
        lambda: select_from_chunks(
            chunks,
            sample_rate=states.sample_rate,
            library=library,
            velocity_scale=scale,
            ranges=ranges,
            shape=options["shape"],
        )
    )
    print(f"record {args.record}: {n} samples, {int(data.used.sum())} fitted, {args.library}")
    print(f"in memory: {cpu_m:.2f} CPU-s, peak {peak_m / 2**20:.1f} MiB, {memory.terms}")
    print(
        f"chunks of {args.chunk_size}: {cpu_s:.2f} CPU-s, peak {peak_s / 2**20:.1f} MiB, "
        f"{streamed.terms}"
    )
    got = dict(_numbers(streamed.to_dict()))
    worst = {"relative": (0.0, ""), "delta_bic": (0.0, ""), "cv_gain": (0.0, "")}
    for path, value in _numbers(memory.to_dict()):
        kind = next((k for k in ("delta_bic", "cv_gain") if path.endswith(k)), "relative")
        if kind != "relative":  # differences of near-equal numbers: compared absolutely
            worst[kind] = max(worst[kind], (abs(got[path] - value), path))
        elif value != 0:
            worst[kind] = max(worst[kind], (abs(got[path] - value) / abs(value), path))
    print(
        "largest difference: relative {:.2e} ({}); delta_bic {:.2e} ({}); cv_gain {:.2e}".format(
            *worst["relative"], *worst["delta_bic"], worst["cv_gain"][0]
        )
    )


if __name__ == "__main__":
    main()
