"""Configuration: presets load, bad values give one clear error naming the parameter and range."""
import pytest

from mesoscales.config import ConfigError, from_dict, inputs_dir, load, parse_override


@pytest.mark.parametrize("preset", ["ci", "quick", "paper", "paper_peak"])
def test_presets_load(preset):
    cfg = load(preset)
    assert cfg.name == preset
    assert cfg.sample.r_min * cfg.sample.size_ratio == pytest.approx(cfg.sample.r_max)
    # r_mean = (r_min + r_max) / 2 for radii uniform by number
    assert (cfg.sample.r_min + cfg.sample.r_max) / 2 == pytest.approx(cfg.sample.r_mean)


@pytest.mark.parametrize(
    "data, words",
    [
        ({"sample": {"r_mean": -1e-3}}, ["sample.r_mean", "out of range"]),
        ({"preparation": {"void_ratios": [0.8, 0.7, 0.1]}}, ["preparation.void_ratios[2]", "0.35"]),
        ({"triaxial": {"strain": 1.5}}, ["triaxial.strain", "(0, 1)"]),
        ({"sample": {"colour": 3}}, ["unknown key sample.colour"]),
        ({"nonsense": {}}, ["unknown section [nonsense]"]),
        ({"sample": {"n_particles": "many"}}, ["sample.n_particles", "integer"]),
        ({"preparation": {"void_ratios": [0.7, 0.8], "names": ["a", "b"]}}, ["strictly decreasing"]),
        ({"triaxial": {"rate_control": "fast"}}, ["triaxial.rate_control", "'constant'", "'kinetic'"]),
        ({"triaxial": {"strain_rate": 2.0, "max_strain_rate": 1.0}}, ["triaxial.max_strain_rate", "[2, 1000]"]),
        ({"triaxial": {"kinetic_target": 0.0}}, ["triaxial.kinetic_target", "(0, 1]"]),
        ({"triaxial": {"neighbor_skin": 0.0}}, ["triaxial.neighbor_skin", "[0.01, 5]"]),
    ],
)
def test_bad_config_one_line(data, words):
    with pytest.raises(ConfigError) as exc:
        from_dict(data)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_overrides_and_unknown_preset(tmp_path):
    cfg = load("ci", overrides=dict([parse_override("triaxial.strain=0.05")]))
    assert cfg.triaxial.strain == 0.05
    with pytest.raises(ConfigError, match="unknown preset"):
        load("no-such-preset")
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_override("strain0.1")
    assert (inputs_dir() / "ci.toml").exists()


def test_extends_takes_the_base_and_replaces_keys(tmp_path):
    """``extends``: a file that names a base preset is that preset with the file's keys replacing
    the base's one by one (other keys of a section kept), under the file's own name; a base given
    as a relative path is found beside the file; a cycle and a missing base are clear errors."""
    import dataclasses

    (tmp_path / "a.toml").write_text('extends = "ci"\n[triaxial]\nstrain = 0.05\n')
    a, ci = load(tmp_path / "a.toml"), load("ci")
    assert a.name == "a" and a.triaxial.strain == 0.05
    assert dataclasses.replace(a, name="ci", triaxial=dataclasses.replace(a.triaxial, strain=ci.triaxial.strain)) == ci
    (tmp_path / "b.toml").write_text('name = "bee"\nextends = "a.toml"\n[sample]\nseed = 7\n')
    b = load(tmp_path / "b.toml", overrides={"triaxial.snapshot_every": 0.05})
    assert (b.name, b.sample.seed, b.triaxial.strain, b.triaxial.snapshot_every) == ("bee", 7, 0.05, 0.05)
    assert b.sample.n_particles == ci.sample.n_particles
    (tmp_path / "c.toml").write_text('extends = "d.toml"\n')
    (tmp_path / "d.toml").write_text('extends = "c.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load(tmp_path / "c.toml")
    (tmp_path / "e.toml").write_text('extends = "no-such-preset"\n')
    with pytest.raises(ConfigError, match="unknown preset 'no-such-preset'"):
        load(tmp_path / "e.toml")
    (tmp_path / "f.toml").write_text("extends = 3\n")
    with pytest.raises(ConfigError, match="extends = 3 must be"):
        load(tmp_path / "f.toml")


def test_config_json_roundtrip():
    import json

    cfg = load("ci")
    again = from_dict({k: v for k, v in json.loads(cfg.to_json()).items() if k != "name"}, name=cfg.name)
    assert again == cfg


def test_results_of_an_older_config_still_match(tmp_path):
    """A product whose stored config lacks an option added since (at its default) still matches the
    config, so finished results are not recomputed, as does one stored under another name; a
    changed value does not match."""
    import json

    import xarray as xr

    from mesoscales.dem.engine import DEM_MODEL
    from mesoscales.dem.study import _config_matches

    cfg = load("ci")
    old = json.loads(cfg.to_json())
    del old["triaxial"]["mass_scaling"]
    del old["boundary"]
    p = tmp_path / "macro.nc"
    xr.Dataset(attrs={"config": json.dumps(old), "dem_model": str(DEM_MODEL)}).to_netcdf(p)
    assert _config_matches(p, cfg)
    # the name is a label: the same values under another preset's name match too
    assert _config_matches(p, load("ci", overrides={"name": "ci_renamed"}))
    old["triaxial"]["strain_rate"] = 1.0
    xr.Dataset(attrs={"config": json.dumps(old), "dem_model": str(DEM_MODEL)}).to_netcdf(p)
    assert not _config_matches(p, cfg)
