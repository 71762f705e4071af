"""Configuration: presets load, bad values give one clear error naming the parameter and range."""
import pytest

from mesoscales.config import ConfigError, from_dict, inputs_dir, load, parse_override


@pytest.mark.parametrize("preset", ["ci", "quick", "paper", "paper_peak", "paper_medium_peak"])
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
        ({"preparation": {"void_ratios": [0.8, 0.8], "names": ["a", "b"]}}, ["strictly decreasing"]),  # two equal
        # a sample's name names its files (snapshots_<name>.nc, restart/<name>/): no path, no blank
        ({"preparation": {"void_ratios": [0.8, 0.7], "names": ["a", "../b"]}}, ["preparation.names[1] = '../b'", "letters"]),
        ({"preparation": {"void_ratios": [0.8, 0.7], "names": ["a b", "c"]}}, ["preparation.names[0] = 'a b'"]),
        ({"preparation": {"void_ratios": [0.8, 0.7], "names": ["", "c"]}}, ["preparation.names[0] = ''"]),
        ({"triaxial": {"rate_control": "fast"}}, ["triaxial.rate_control", "'constant'", "'kinetic'"]),
        ({"triaxial": {"strain_rate": 2.0, "max_strain_rate": 1.0}}, ["triaxial.max_strain_rate", "[2, 1000]"]),
        ({"triaxial": {"kinetic_target": 0.0}}, ["triaxial.kinetic_target", "(0, 1]"]),
        ({"triaxial": {"neighbor_skin": 0.0}}, ["triaxial.neighbor_skin", "[0.01, 5]"]),
        ({"material": {"tangential_damping": 1.5}}, ["material.tangential_damping", "[0, 1]"]),
        ({"material": {"rolling_friction": -0.1}}, ["material.rolling_friction", "[0, 1]"]),
        ({"material": {"rolling_stiffness_ratio": 0.0}}, ["material.rolling_stiffness_ratio", "(0, 10]"]),
        ({"triaxial": {"damping_frame": "relative"}}, ["triaxial.damping_frame", "'absolute'", "'affine'"]),
        ({"material": {"wall_group_radius": "mean"}}, ["material.wall_group_radius", "'weighted'", "'centre'"]),
        # LAMMPS holds 32 groups, two per wall group and two more: 16 wall groups failed in LAMMPS
        ({"material": {"wall_types": 16}}, ["material.wall_types = 16", "[1, 15]"]),
        ({"material": {"wall_types": 3}}, ["material.wall_types = 3 must divide material.n_types = 16"]),
        ({"material": {"wall_group_radius": 3}}, ["material.wall_group_radius = 3 must be a string"]),
        ({"preparation": {"void_ratios": [0.8, 0.7], "names": ["a"]}}, ["same, non-zero length"]),
        ({"preparation": {"void_ratios": [0.8, 0.7], "names": ["a", "a"]}}, ["preparation.names must be unique"]),
        ({"preparation": {"void_ratios": 0.8}}, ["preparation.void_ratios must be a list"]),
        ({"preparation": {"unreachable": "skip"}}, ["preparation.unreachable = 'skip'", "'error' or 'nearest'"]),
        ({"sample": {"n_particles": 100.5}}, ["sample.n_particles = 100.5 must be an integer"]),
        ({"boundary": 3}, ["boundary = 3 must be a string", "'walls', 'periodic'"]),
        ({"sample": 3}, ["[sample] must be a table"]),
        ({"triaxial_by_sample": 3}, ["[triaxial_by_sample] must be a table of tables"]),
        ({"triaxial_by_sample": {"dense": 3}}, ["triaxial_by_sample.dense must be a table of triaxial keys"]),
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


def test_config_files_and_overrides_that_are_wrong(tmp_path, monkeypatch):
    """A config path that does not exist, a file that is not TOML, an override without a key (not
    a top-level one); a whole number written as a float is the integer it means; the presets'
    directory can be moved with MESOSCALES_INPUTS (and a preset name is looked up there)."""
    with pytest.raises(ConfigError, match="config file '.*absent.toml' does not exist"):
        load(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sample\nn_particles = 3\n")
    with pytest.raises(ConfigError, match="bad.toml: invalid TOML: "):
        load(bad)
    with pytest.raises(ConfigError, match="override 'sample' must be section.key=value \\(or one of name, boundary=value\\)"):
        load("ci", overrides={"sample": 3})
    cfg = load("ci", overrides={"sample.n_particles": 400.0})
    assert cfg.sample.n_particles == 400 and isinstance(cfg.sample.n_particles, int)
    ci = load("ci")
    (tmp_path / "mine.toml").write_text((inputs_dir() / "ci.toml").read_text())
    monkeypatch.setenv("MESOSCALES_INPUTS", str(tmp_path))
    assert inputs_dir() == tmp_path and load("mine").sample == ci.sample
    with pytest.raises(ConfigError, match="unknown preset 'ci'; available: bad, mine"):
        load("ci")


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


def test_triaxial_keys_of_one_sample(tmp_path):
    """[triaxial_by_sample.<name>]: that sample's test runs with the study's [triaxial] section
    and its own keys replaced (Config.for_sample, what its products store, without the table);
    the other samples run the study's; the table survives the JSON round trip and a dotted
    --set; keys that would change what is measured (strain, confining stress, snapshot grid), an
    unknown sample and an invalid merged section are one-line errors naming the table."""
    import json

    from mesoscales.dem.study import preparation_inputs

    (tmp_path / "p.toml").write_text('extends = "ci"\n[triaxial_by_sample.dense]\nstrain_rate = 2.5\n'
                                     'rate_control = "schedule"\nrate_schedule = [[0, 0.5], [0.01, 1]]\n')
    cfg = load(tmp_path / "p.toml")
    ci = load("ci")
    dense, loose = cfg.for_sample("dense"), cfg.for_sample("loose")
    assert dense.triaxial.strain_rate == 2.5 and dense.triaxial.rate_schedule == ((0, 0.5), (0.01, 1))
    assert dense.triaxial.strain == ci.triaxial.strain and dense.triaxial_by_sample == ()
    assert loose.triaxial == ci.triaxial and loose.for_sample("loose") == loose
    assert ci.for_sample("dense") is ci
    again = from_dict({k: v for k, v in json.loads(cfg.to_json()).items() if k != "name"}, name=cfg.name)
    assert again == cfg
    # the preparation does not read the per-sample keys: changing them reuses a preparation
    assert preparation_inputs(cfg).to_json() == preparation_inputs(ci).to_json().replace('"ci"', '"p"')
    dotted = load("ci", overrides={"triaxial_by_sample.dense.strain_rate": 2.5})
    assert dotted.for_sample("dense").triaxial.strain_rate == 2.5 and dotted.for_sample("medium").triaxial == ci.triaxial
    for over, words in [({"triaxial_by_sample.dense.strain": 0.1}, ["triaxial_by_sample.dense.strain", "may set only"]),
                        ({"triaxial_by_sample.solid.strain_rate": 1.0}, ["[triaxial_by_sample.solid]", "not a sample"]),
                        ({"triaxial_by_sample.dense.strain_rate": -1.0}, ["[triaxial_by_sample.dense]",
                                                                          "triaxial.strain_rate", "(0, 1000]"]),
                        ({"triaxial_by_sample.dense.rate_control": "schedule"}, ["[triaxial_by_sample.dense]", "rate_schedule"]),
                        ({"triaxial_by_sample.dense.strain_rate": "fast"}, ["triaxial_by_sample.dense.strain_rate", "number"])]:
        with pytest.raises(ConfigError) as exc:
            load("ci", overrides=over)
        assert "\n" not in str(exc.value) and all(w in str(exc.value) for w in words), str(exc.value)


def test_a_sample_test_is_current_for_its_own_keys(tmp_path):
    """A sample's stored test (macro_<name>.nc holds cfg.for_sample(name)) is current while its own
    keys and the study's section are unchanged, whatever another sample's keys are."""
    import xarray as xr

    from mesoscales.dem.engine import DEM_MODEL
    from mesoscales.dem.study import _triaxial_current

    cfg = load("ci", overrides={"triaxial_by_sample.dense.strain_rate": 2.5})
    for f in ("macro_dense.nc", "snapshots_dense.nc"):
        xr.Dataset(attrs={"config": cfg.for_sample("dense").to_json(), "dem_model": str(DEM_MODEL)}).to_netcdf(tmp_path / f)
    assert _triaxial_current(cfg, tmp_path, "dense")
    assert _triaxial_current(load("ci", overrides={"triaxial_by_sample.dense.strain_rate": 2.5,
                                                   "triaxial_by_sample.loose.strain_rate": 1.0}), tmp_path, "dense")
    assert not _triaxial_current(load("ci"), tmp_path, "dense")
    assert not _triaxial_current(load("ci", overrides={"triaxial_by_sample.dense.strain_rate": 1.0}), tmp_path, "dense")


@pytest.mark.parametrize("strain, every, grid", [
    (0.2, 0.01, [round(0.01 * k, 10) for k in range(21)]),  # the presets: 21 snapshots, the last at 0.2
    (0.3, 0.1, [0.0, 0.1, 0.2, 0.3]),  # 0.3 / 0.1 = 2.9999999999999996 in floating point: still 3 steps
    (0.042, 0.01, [0.0, 0.01, 0.02, 0.03, 0.04, 0.042]),  # the test ended at 0.04 before
    (0.2, 0.03, [0.0, 0.03, 0.06, 0.09, 0.12, 0.15, 0.18, 0.2]),  # and this one at 0.21
    (0.02, 0.05, [0.0, 0.02]),  # and this one at 0: no shear at all
])
def test_snapshot_strains_end_at_the_strain(strain, every, grid):
    """The snapshot grid is every snapshot_every from 0 and ends at the configured strain, where the
    test stops; a strain off the grid adds a last snapshot instead of being rounded to it."""
    from mesoscales.config import from_dict

    tc = from_dict({"triaxial": {"strain": strain, "snapshot_every": every, "log_every": min(every, 0.001)}}).triaxial
    assert tc.snapshot_strains() == grid
    logs = tc.log_strains()
    assert logs[0] == 0.0 and logs[-1] == pytest.approx(strain, abs=1e-12) and set(grid) <= set(logs) | {strain}


def test_coerce_types_of_a_section_by_its_defaults():
    """The loader checks each key against its default's type. No preset key is a bool today, so the
    bool rule is checked on a section made for the test: TOML's true / false only (1 is not true), and
    an int key refuses true (a bool is an int to Python) while a float key takes an integer."""
    from dataclasses import dataclass

    from mesoscales.config import _coerce

    @dataclass(frozen=True)
    class Section:
        flag: bool = False
        count: int = 1
        x: float = 0.5
        grid: tuple = (1, 2)

    assert _coerce(Section, "s", "flag", True) is True
    for bad in (1, "yes"):
        with pytest.raises(ConfigError, match=r"s\.flag = .* must be true or false"):
            _coerce(Section, "s", "flag", bad)
    with pytest.raises(ConfigError, match=r"s\.count = True must be an integer"):
        _coerce(Section, "s", "count", True)
    assert _coerce(Section, "s", "count", 3.0) == 3 and isinstance(_coerce(Section, "s", "count", 3.0), int)
    assert _coerce(Section, "s", "x", 2) == 2.0 and isinstance(_coerce(Section, "s", "x", 2), float)
    assert _coerce(Section, "s", "grid", [[1, 2], 3]) == ((1, 2), 3)
    with pytest.raises(ConfigError, match=r"unknown key s\.nope; allowed: count, flag, grid, x"):
        _coerce(Section, "s", "nope", 1)
