"""Writes a small ImagCDF file with the reference Python writer (cdflib), compressed as the CDF
library compresses: GZIP per variable (`variables`) or the whole file (`file`). One UTC day of
one-minute values: X = k / 2, Y = -k, Z = 40000 + k (k the minute of the day), F missing
(99999.0) every 100th minute. Usage: python3 tests/make_imagcdf.py OUT.cdf variables|file|separate

`separate` writes the layout of an observatory whose scalar and thermometers have their own
rates (uncompressed): X, Y, Z on `GeomagneticVectorTimes` (every minute), S = 48000 + m / 4 on
`GeomagneticScalarTimes` (every 5 minutes, m the minute of the day; missing at m = 100),
Temperature1 = 20 + h / 2 (h the hour) on `Temperature1Times` (hourly, found by DEPEND_0) and
Temperature2 = 30 - h on `TemperatureTimes` (hourly, no DEPEND_0: found by the manual's
name)."""

import sys

import cdflib
import numpy as np
from cdflib.cdfwrite import CDF


def separate(path):
    cdf = CDF(path, cdf_spec={"Compressed": 0}, delete=True)
    cdf.write_globalattrs(
        {
            "FormatDescription": {0: "INTERMAGNET CDF Format"},
            "FormatVersion": {0: "1.3"},
            "IagaCode": {0: "TST"},
            "ElementsRecorded": {0: "XYZS"},
            "PublicationLevel": {0: "4"},
            "PublicationDate": {0: [int(np.ravel(cdflib.cdfepoch.compute_tt2000([2021, 3, 4, 0, 0, 0, 0, 0, 0]))[0]), "CDF_TIME_TT2000"]},
            "ObservatoryName": {0: "Test"},
            "Latitude": {0: [50.5, "CDF_DOUBLE"]},
            "Longitude": {0: [4.25, "CDF_DOUBLE"]},
            "Elevation": {0: [225.0, "CDF_DOUBLE"]},
            "Institution": {0: "Nobody"},
        }
    )

    def spec_of(name, data_type):
        return {"Variable": name, "Data_Type": data_type, "Num_Elements": 1, "Rec_Vary": True, "Dim_Sizes": []}

    def times(step_minutes, count):
        return np.array(
            cdflib.cdfepoch.compute_tt2000(
                [[2020, 6, 1, int(m * step_minutes // 60), int(m * step_minutes % 60), 0, 0, 0, 0] for m in range(count)]
            ),
            dtype=np.int64,
        )

    cdf.write_var(spec_of("GeomagneticVectorTimes", 33), var_data=times(1, 1440))
    cdf.write_var(spec_of("GeomagneticScalarTimes", 33), var_data=times(5, 288))
    cdf.write_var(spec_of("Temperature1Times", 33), var_data=times(60, 24))
    cdf.write_var(spec_of("TemperatureTimes", 33), var_data=times(60, 24))
    k = np.arange(1440)
    for name, values in [("X", k / 2.0), ("Y", -1.0 * k), ("Z", 40000.0 + k)]:
        attrs = {"FILLVAL": [99999.0, "CDF_DOUBLE"], "DEPEND_0": "GeomagneticVectorTimes", "FIELDNAM": "Geomagnetic Field Element " + name}
        cdf.write_var(spec_of("GeomagneticField" + name, 45), var_attrs=attrs, var_data=values.astype(np.float64))
    m = np.arange(288) * 5
    s = 48000.0 + m / 4.0
    s[20] = 99999.0
    attrs = {"FILLVAL": [99999.0, "CDF_DOUBLE"], "DEPEND_0": "GeomagneticScalarTimes", "FIELDNAM": "Geomagnetic Field Element S"}
    cdf.write_var(spec_of("GeomagneticFieldS", 45), var_attrs=attrs, var_data=s)
    h = np.arange(24)
    attrs = {"FILLVAL": [99999.0, "CDF_DOUBLE"], "DEPEND_0": "Temperature1Times", "FIELDNAM": "Temperature sensor", "UNITS": "Celsius"}
    cdf.write_var(spec_of("Temperature1", 45), var_attrs=attrs, var_data=20.0 + h / 2.0)
    attrs = {"FILLVAL": [99999.0, "CDF_DOUBLE"], "FIELDNAM": "Temperature electronics", "UNITS": "Celsius"}
    cdf.write_var(spec_of("Temperature2", 45), var_attrs=attrs, var_data=30.0 - h)
    cdf.close()


def main(path, mode):
    if mode == "separate":
        separate(path)
        return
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
