#!/usr/bin/env python3
"""Writes tests/fixtures/noise/allantools-oadev.json: allantools' overlapping Allan deviation
(and NIST SP 1065 edf and chi-squared intervals) of a simulated static record, for the test
tests/api/noise.rs, which checks gyrocal against these numbers within 1e-9 relative.

allantools is never a dependency of gyrocal, of its build or of CI: this script ran once.

    python3 -m venv /tmp/allan-venv && /tmp/allan-venv/bin/pip install allantools
    cargo build
    /tmp/allan-venv/bin/python scripts/allan-fixture.py target/debug/gyrocal \
        > tests/fixtures/noise/allantools-oadev.json
"""
import csv
import io
import json
import subprocess
import sys

import allantools
import numpy as np
import scipy

SIMULATE = ["simulate", "--static", "409.6", "--rate-hz", "10", "--seed", "23",
            "--decimals", "shortest"]
RATE_HZ = 10.0
PER_OCTAVE = 4
CONFIDENCE = 0.95


def main():
    gyrocal = sys.argv[1]
    text = subprocess.run([gyrocal, *SIMULATE], check=True, capture_output=True,
                          text=True).stdout
    rows = list(csv.DictReader(io.StringIO(text)))
    # float() is correctly rounded, as gyrocal's reader: the same bits.
    axes = {a: np.array([float(r["g" + a]) for r in rows]) for a in "xyz"}
    n = len(rows)
    max_m = (n - 1) // 2
    ms = []
    i = 0
    while True:
        m = int(np.floor(2.0 ** (i / PER_OCTAVE) + 0.5))
        if m > max_m:
            break
        if not ms or ms[-1] != m:
            ms.append(m)
        i += 1
    taus = np.array(ms) / RATE_HZ
    out = {
        "made_by": "scripts/allan-fixture.py (allantools %s, numpy %s, scipy %s): "
                   "gyrocal %s; allantools.oadev(g, rate=%g, data_type='freq', taus=m/rate)"
                   % (allantools.__version__, np.__version__, scipy.__version__,
                      " ".join(SIMULATE), RATE_HZ),
        "samples": n,
        "rate_hz": RATE_HZ,
        "per_octave": PER_OCTAVE,
        "m": ms,
        "axes": {},
        "edf_simple": {},
        "confidence": CONFIDENCE,
        "intervals": [],
    }
    for a, y in axes.items():
        t, dev, _err, ns = allantools.oadev(y, rate=RATE_HZ, data_type="freq", taus=taus)
        out["axes"][a] = {
            "tau_s": [float(v) for v in t],
            "adev_dps": [float(v) for v in dev],
            "terms": [int(v) for v in ns],
        }
    for name, alpha in [("white_fm", 0), ("flicker_fm", -1), ("random_walk_fm", -2)]:
        out["edf_simple"][name] = [float(allantools.edf_simple(n + 1, m, alpha)) for m in ms]
    for dev, edf in [(1.0, 1.0), (1.0, 2.5), (0.01, 7.3), (2.0, 41.9), (1e-3, 701.1),
                     (5e-2, 39999.1)]:
        lo, hi = allantools.confidence_interval(dev, edf, CONFIDENCE)
        out["intervals"].append({"dev": dev, "edf": edf, "ci": [float(lo), float(hi)]})
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")


main()
