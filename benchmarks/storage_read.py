"""Reading speed of the stored files for the figures: one run folder against another.

Reads, as the figures do (``pde_granular.io.derived.open_stored``: plain
``xarray.open_dataset`` plus the velocities and strain rates derived from the stored
increments where a file does not store them), what the paper's figures read (the
pressure and channel of ``results.nc``; ``u``, ``v``, ``vx``, ``vy``, ``u_total``,
``v_total`` of ``dic.nc``; the figures' strains of ``strain.nc``), alternately from
the two folders, and prints the median time of each and their ratio. Run it on two
runs of the same scene written with different storage settings, e.g. a run of the
previous release against one of this::

    python benchmarks/storage_read.py OLD_RUN NEW_RUN --repeat 15

A ratio below 1 means the new files read faster.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from pde_granular.io.derived import open_stored

#: file -> variables the figures read from it
READ = {
    "results.nc": ("pressure", "channel_mask"),
    "dic.nc": ("u", "v", "vx", "vy", "u_total", "v_total"),
    "strain.nc": ("volumetric_rate", "shear_rate", "volumetric_increment", "gamma_xy_increment"),
}


def read_for_figures(folder: Path) -> float:
    """Seconds to open and load the figures' variables of a run folder."""
    t0 = time.perf_counter()
    for name, variables in READ.items():
        with open_stored(folder / name) as ds:
            for var in variables:
                ds[var].load()
    return time.perf_counter() - t0


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("baseline", type=Path)
    parser.add_argument("candidate", type=Path)
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args(argv)
    sizes = {}
    for folder in (args.baseline, args.candidate):
        sizes[folder] = sum((folder / name).stat().st_size for name in READ) / 1e6
        read_for_figures(folder)  # warm the page cache for both alike
    times = {args.baseline: [], args.candidate: []}
    for i in range(args.repeat):
        # interleaved, and the order alternates, so that drifts of a shared machine
        # fall on both alike
        order = (args.baseline, args.candidate) if i % 2 == 0 else (args.candidate, args.baseline)
        for folder in order:
            times[folder].append(read_for_figures(folder))
    base = statistics.median(times[args.baseline])
    cand = statistics.median(times[args.candidate])
    for folder, label in ((args.baseline, "baseline"), (args.candidate, "candidate")):
        print(f"{label:9s} {folder}: {sizes[folder]:.1f} MB, median "
              f"{statistics.median(times[folder]) * 1e3:.0f} ms over {args.repeat} reads")
    print(f"ratio candidate / baseline: {cand / base:.2f}")


if __name__ == "__main__":
    main()
