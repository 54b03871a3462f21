#!/usr/bin/env python3
"""The `geomag correct` job as a minimal numpy script, for the whole-process comparison of the
pipeline benchmark: read a 1 Hz IAGA-2002 day, apply a calibration matrix and offsets
(calibration.json: `matrix`, `offset`), write the corrected X, Y, Z, F as IAGA-2002.

usage: correct_numpy.py DAY.sec calibration.json OUT.sec
"""
import json
import sys

import numpy as np


def main(day, calibration, out):
    with open(day) as f:
        lines = f.read().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("DATE"))
    header, columns, rows = lines[:start], lines[start], lines[start + 1:]
    elements = [c[3:] for c in columns.split()[3:7]]
    values = np.loadtxt(rows, usecols=(3, 4, 5, 6))
    values[values >= 88888.0] = np.nan
    # Vector columns to (north, east, down): HEZ / XYZ as they are, EHZ reordered.
    order = [1, 0, 2] if elements[:3] == ["E", "H", "Z"] else [0, 1, 2]
    uvw = values[:, order]
    cal = json.load(open(calibration))
    xyz = uvw @ np.array(cal["matrix"]).T + np.array(cal["offset"])
    f = values[:, 3]
    station = columns.split()[3][:3]
    with open(out, "w") as o:
        for line in header:
            if line.startswith(" Reported"):
                line = " Reported               XYZF" + " " * 41 + "|"
            o.write(line + "\n")
        o.write("DATE       TIME         DOY     %sX      %sY      %sZ      %sF   |\n"
                % ((station,) * 4))
        table = np.column_stack([xyz, f])
        table = np.where(np.isnan(table), 99999.0, table)
        for row, v in zip(rows, table):
            o.write("%s %10.2f%10.2f%10.2f%10.2f\n" % (row[:30], v[0], v[1], v[2], v[3]))


if __name__ == "__main__":
    main(*sys.argv[1:4])
