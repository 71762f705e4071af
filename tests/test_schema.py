"""The schema module is the single source of data_schema.md."""
from pathlib import Path

import xarray as xr
import pytest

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
