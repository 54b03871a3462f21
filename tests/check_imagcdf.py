"""Reads an ImagCDF file with the reference Python reader (cdflib) and prints its contents as
JSON for the Rust tests: global attributes, the vector's times (ISO 8601 from TT2000) and those
of every time variable, each data variable's values and attributes. Exit status 1 when cdflib cannot read the file."""

import json
import sys

import cdflib
import numpy


def plain(value):
    """A JSON-able copy of what cdflib returns."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def main(path):
    cdf = cdflib.CDF(path)
    info = cdf.cdf_info()
    out = {"globals": {}, "variables": {}, "attributes": {}, "times": [], "time_variables": {}}
    for name, entries in cdf.globalattsget().items():
        values = []
        for entry in entries:
            if name == "PublicationDate":
                values.append(str(cdflib.cdfepoch.encode_tt2000(int(entry))))
            else:
                values.append(plain(entry))
        out["globals"][name] = values
    for name in info.zVariables:
        data = cdf.varget(name)
        if name.endswith("Times"):
            # cdflib's own TT2000 conversion, vectorised (its per-value encode_tt2000 gives the
            # same text and takes 15 s on a 1-s day).
            times = numpy.datetime_as_string(cdflib.cdfepoch.to_datetime(data), unit="ns").tolist()
            out["time_variables"][name] = times
            if name in ("DataTimes", "GeomagneticVectorTimes"):
                out["times"] = times
        else:
            out["variables"][name] = plain(data)
            out["attributes"][name] = {k: plain(v) for k, v in cdf.varattsget(name).items()}
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
