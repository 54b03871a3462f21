"""Writes a small ImagCDF file with the reference Python writer (cdflib), compressed as the CDF
library compresses: GZIP per variable (`variables`) or the whole file (`file`). One UTC day of
one-minute values: X = k / 2, Y = -k, Z = 40000 + k (k the minute of the day), F missing
(99999.0) every 100th minute. Usage: python3 tests/make_imagcdf.py OUT.cdf variables|file"""

import sys

import cdflib
import numpy as np
from cdflib.cdfwrite import CDF


def main(path, mode):
    spec = {"Compressed": 6 if mode == "file" else 0}
    cdf = CDF(path, cdf_spec=spec, delete=True)
    cdf.write_globalattrs(
        {
            "FormatDescription": {0: "INTERMAGNET CDF Format"},
            "FormatVersion": {0: "1.3"},
            "IagaCode": {0: "TST"},
            "ElementsRecorded": {0: "XYZF"},
            "PublicationLevel": {0: "4"},
            "ObservatoryName": {0: "Test"},
            "Latitude": {0: [50.5, "CDF_DOUBLE"]},
            "Longitude": {0: [4.25, "CDF_DOUBLE"]},
            "Elevation": {0: [225.0, "CDF_DOUBLE"]},
            "Institution": {0: "Nobody"},
        }
    )
    k = np.arange(1440)
    times = cdflib.cdfepoch.compute_tt2000([[2020, 6, 1, int(m // 60), int(m % 60), 0, 0, 0, 0] for m in k])
    compress = 6 if mode == "variables" else 0
    def spec_of(name, data_type):
        return {
            "Variable": name,
            "Data_Type": data_type,
            "Num_Elements": 1,
            "Rec_Vary": True,
            "Dim_Sizes": [],
            "Compress": compress,
            "Block_Factor": 256,
        }
    cdf.write_var(spec_of("DataTimes", 33), var_data=np.array(times, dtype=np.int64))
    f = 48000.0 + k * 0.25
    f[::100] = 99999.0
    for name, values in [("X", k / 2.0), ("Y", -1.0 * k), ("Z", 40000.0 + k), ("F", f)]:
        attrs = {"FILLVAL": [99999.0, "CDF_DOUBLE"], "DEPEND_0": "DataTimes", "FIELDNAM": "Geomagnetic Field Element " + name}
        cdf.write_var(spec_of("GeomagneticField" + name, 45), var_attrs=attrs, var_data=values.astype(np.float64))
    cdf.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
