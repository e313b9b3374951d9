"""The summary's section on the run's own pressure error names each region it reports."""

from pde_granular.app.summary import _error_lines


def test_error_lines_report_every_region_and_older_estimates():
    estimate = {"frames": 20, "fine_spacing": 2.5e-3, "factor": 2, "source": "image",
                "order": 2.0, "rms": 8e-4, "max": 3.4e-2, "max_difference": 2.6e-2,
                "max_beyond_corners": 3.3e-2, "max_corners": 3.4e-2, "corner_cells": 203,
                "max_invaded": 1.6e-2, "max_beyond_corners_settled": 3.3e-2,
                "analytic_max": 2.56e-3, "analytic_frames": 4}
    text = "\n".join(_error_lines(estimate))
    for piece in ("RMS over the packing: 0.0008 p_in",
                  "beyond one cell from the channel's re-entrant corners: 0.033 p_in",
                  "at those corners", "203 over the frames): 0.034 p_in",
                  "one frame before (1 ms of transient): 0.016 p_in",
                  "maximum over the packing: 0.034 p_in (plain difference 0.026 p_in)",
                  "before the channel forms (4 frames): 0.00256 p_in"):
        assert piece in text, (piece, text)
    # an estimate without the regions (grid masks of an older run) still reads
    older = {k: v for k, v in estimate.items() if not k.startswith(("max_", "corner"))}
    older["max_difference"] = 2.6e-2
    text = "\n".join(_error_lines(older))
    assert "corners" not in text and "maximum over the packing: 0.034 p_in" in text
    assert _error_lines({"skipped": "the estimate covers pure diffusion only"})[-1].endswith(
        "pure diffusion only")
