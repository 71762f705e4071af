"""The schema module is the single source of data_schema.md."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from mesoscales import schema


def test_data_schema_md_is_current():
    doc = (Path(__file__).resolve().parents[1] / "data_schema.md").read_text()
    assert doc == schema.render_document(), "regenerate with: python -m mesoscales.schema > data_schema.md"


def test_validate_rejects_wrong_units_and_missing_attrs():
    ds = xr.Dataset({"void_ratio": ("sample", [0.8])}, coords={"sample": ["a"]})
    with pytest.raises(schema.SchemaError, match="missing global attribute"):
        schema.validate(ds, "preparation")
    ds.attrs.update(product="preparation", mesoscales_version="0", config="{}")
    ds["void_ratio"].attrs["units"] = "m"
    with pytest.raises(schema.SchemaError, match="units"):
        schema.validate(ds)
    schema.annotate(ds, "preparation")
    schema.validate(ds)
    ds["mystery"] = ("sample", [1.0])
    with pytest.raises(schema.SchemaError, match="not in the schema"):
        schema.validate(ds)


def _macro(dims, shape):
    """A ``macro`` dataset with one schema variable (q) of the given dims and the required attributes."""
    ds = xr.Dataset({"deviatoric_stress": (dims, np.ones(shape))})
    ds.attrs.update(product="macro", mesoscales_version="0", config="{}")
    return schema.annotate(ds, "macro")


def test_validate_dims_drops_leading_sample_or_strain_and_allows_realizations():
    # q is (sample, record) in the schema: one sample's file may drop "sample" and a study of
    # realizations adds a leading "realization"; any other order or dimension is refused
    schema.validate(_macro(("sample", "record"), (2, 5)))
    schema.validate(_macro(("record",), (5,)))
    schema.validate(_macro(("realization", "sample", "record"), (3, 2, 5)))
    schema.validate(_macro(("realization", "record"), (3, 5)))
    for dims in [("record", "sample"), ("sample", "stage"), ("wall", "sample", "record"), ("sample", "record", "record2")]:
        with pytest.raises(schema.SchemaError, match="deviatoric_stress.*schema says"):
            schema.validate(_macro(dims, (2,) * len(dims)))
    # snapshots' positions are (sample, strain, particle, component): either or both leading dims may go
    for dims in [("sample", "strain", "particle", "component"), ("strain", "particle", "component"),
                 ("sample", "particle", "component"), ("particle", "component")]:
        assert schema._match_dims(dims, schema.PRODUCTS["snapshots"]["position"].dims)
    assert not schema._match_dims(("particle",), schema.PRODUCTS["snapshots"]["position"].dims)


def test_validate_extra_variables_need_a_long_name_and_products_must_be_known():
    ds = _macro(("record",), (4,))
    ds["note"] = ("record", [0.0] * 4, {"long_name": "an extra column"})
    schema.validate(ds)  # a variable the schema does not know is allowed with a long_name
    with pytest.raises(schema.SchemaError, match="unknown product 'nonsense'.*known: .*macro"):
        schema.validate(ds, "nonsense")
    ds.attrs.pop("product")
    with pytest.raises(schema.SchemaError, match="unknown product None"):
        schema.validate(ds)
    # the analysis products register when their module is imported: a fresh process that imports
    # only the schema knows them all the same
    code = ("from mesoscales import schema; import sys; "
            "print(*[p for p in ('chains', 'autocorr', 'network', 'flow', 'paths') if schema._table(p)], "
            "'mesoscales.chains' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["chains", "autocorr", "network", "flow", "paths", "True"]


def test_annotate_sets_the_schema_units_and_leaves_other_variables():
    ds = xr.Dataset({"mean_stress": ("record", np.ones(3)), "extra": ("record", np.zeros(3), {"units": "kg"})})
    schema.annotate(ds, "macro")
    assert ds["mean_stress"].attrs == {"units": "Pa", "long_name": "mean stress p = tr(sigma)/3"}
    assert ds["extra"].attrs == {"units": "kg"} and ds.attrs["product"] == "macro"
    assert schema.as_index([1.0, 2.0]).dtype == np.int64
