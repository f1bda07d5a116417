#!/usr/bin/env python3
"""The allantools side of BENCHMARKS.md's noise comparison: read a static record (pandas'
C reader, the fastest CSV reader numpy users have) and compute allantools' overlapping ADEV of
each axis at octave taus, as `gyrocal noise` does. Not a dependency of gyrocal.

    /tmp/allan-venv/bin/pip install allantools pandas
    /tmp/allan-venv/bin/python scripts/allan-bench.py static-1h-1khz.csv
"""
import sys

import allantools
import pandas

frame = pandas.read_csv(sys.argv[1], comment="#")
t = frame["t_s"].to_numpy()
rate = (len(t) - 1) / (t[-1] - t[0])
for axis in ("gx", "gy", "gz"):
    taus, adev, _, _ = allantools.oadev(frame[axis].to_numpy(), rate=rate, data_type="freq",
                                         taus="octave")
    print(axis, len(taus), adev[0], adev[-1])
