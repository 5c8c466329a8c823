"""The HTML page of ``pilotsim track -o DIR``: the trajectories figure, each parameter's summary and
the process noise, with ``track.json`` beside it. Renders the record it is given (through the one
page writer, :mod:`pilotsim.report.html`, and :func:`pilotsim.files.write_folder`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from pilotsim.files import write_folder
from pilotsim.plot import png
from pilotsim.plot.tracking import trajectories
from pilotsim.records import json_ready
from pilotsim.report.html import Figure, escape, folder_files, page, table
from pilotsim.track.result import TrackResult

INTRO = ("Each parameter as a random walk in a Kalman filter, the process noise chosen by maximum likelihood; "
         "the model linearised at the time-invariant fit (exact in the gains), the remnant's colour whitened by an "
         "AR model. Smoothed: from the whole record; filtered: from the data up to each time. Method: "
         "docs/time-varying.md.")


def summary_rows(result: TrackResult) -> list[list[str]]:
    """Per parameter: the time-invariant fit, the smoothed estimate at the start and at the end with
    their std, its range, and the random walk over the window in standard errors."""
    rows = []
    for name in result.parameters:
        s = result.smoothed[name]
        v, sd = np.asarray(s.value), np.asarray(s.std)
        rows.append([name, f"{result.start.estimates[name]:.4g}", f"{v[0]:.4g} ± {sd[0]:.2g}",
                     f"{v[-1]:.4g} ± {sd[-1]:.2g}", f"{v.min():.4g} … {v.max():.4g}",
                     f"{result.walk_per_window[name]:.3g}", f"{result.band_factor[name]:.2f}"])
    return rows


HEADER = ["parameter", "time-invariant", "start", "end", "range", "walk (std errors)", "band factor"]


def write_track_report(result: TrackResult, out_dir: str | os.PathLike[str]) -> Path:
    """Write ``index.html``, ``figures/track.png`` and ``track.json`` into ``out_dir``."""
    fig = Figure("track", f"{result.file or 'run'}: tracked parameters", png(trajectories(result)))
    base = result.baseline
    arx = ("" if base is None else
           f"<p>Recursive-ARX baseline: forgetting factor {base.forgetting:.5f} (memory {base.memory:g} s, the "
           f"smallest one-step prediction error), {base.fs:g} Hz, delays "
           f"{escape(', '.join(f'{k} {v}' for k, v in base.delays.items()))} samples.</p>")
    jumps = ("<p>No sudden change passed the threshold "
             f"(2 x log-likelihood gain &gt; {result.jump_threshold or 0:.1f}).</p>" if not result.jumps else
             "<p>Sudden changes (smoothed estimates of the blocks either side, +- std):</p>"
             + table(["t, s", "parameter", "before", "after", "2 x log-likelihood gain (best parameter alone)"],
                     [[f"{j.t:.2f}", name, f"{c.before:.4g} ± {c.std_before:.2g}", f"{c.after:.4g} ± {c.std_after:.2g}",
                       f"{j.lr:.1f} ({j.single:.1f})"] for j in result.jumps for name, c in j.changes.items()]))
    notes = "".join(f'<p class="warning">warning: {escape(w)}</p>' for w in result.warnings)
    body = (notes + f"<p>{INTRO}</p><p>File <code>{escape(result.file)}</code>, model <code>{escape(result.model)}</code>, "
            f"{len(result.t)} blocks of {result.block:g} s, whitening AR order {result.noise_order}, "
            f"log-likelihood {result.loglik:.1f} (every parameter constant: {result.loglik_constant:.1f}), "
            f"{result.seconds:.2f} s.</p>" + table(HEADER, summary_rows(result)) + jumps + arx)
    text = json.dumps(json_ready(result.model_dump()))
    return write_folder(out_dir, folder_files(page(f"pilotsim track: {result.file}", body, [fig]), [fig],
                                              **{"track.json": text + "\n"}))
