"""Scenario config: strict TOML, typed values, --set overrides, and errors that name the key."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from realm_swarm.config import (
    Config,
    ConfigError,
    CoverageConfig,
    LidarConfig,
    LinkOverride,
    RadioConfig,
    RobotsConfig,
    RunConfig,
    WorldConfig,
    ZenohConfig,
    build,
    load_config,
    to_toml,
)
from realm_swarm.edges import EdgeParams

FULL_TOML = """\
[run]
swarm = "team-7_b"
seed = 42
dt_s = 0.05
duration_s = 0
lockstep = true
lockstep_timeout_s = 1.5
start_timeout_s = 12.0

[world]
builtin = "office"
map = "maps/office.yaml"

[robots]
count = 3
radius_m = 0.25
u_max_mps = 0.8
starts = [[0.0, 0.0], [1.5, 0.0], [0, 2]]
start_anchor = [1.0, -1.0]
start_spacing_m = 1.0

[lidar]
beams = 720
max_range_m = 25.0
noise_std_m = 0.01

[radio]
model = "range"
comm_range_m = 8.5
loss = 0.1
delay_s = 0.02
filter = false

[[radio.link]]
a = 0
b = 2
loss = 0.5
delay_s = 0.2

[[radio.link]]
a = 1
b = 2

[coverage]
cell_m = 0.5

[zenoh]
mode = "client"
connect = ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
listen = ["tcp/0.0.0.0:7448"]
multicast_scouting = false
lease_ms = 2500
config_file = "configs/zenoh/tls.json5"
shared_memory = true

[edges]
comm_min_m = 6.0
comm_max_m = 9.0
k_alpha = 2.0
coll_min_m = 0.4
coll_max_m = 1.0
k_gamma = 0.5
los_min = 0.1
los_max = 3.0
k_s = 1.5
fusion = "softmin"
fusion_c = 2.0
softmin_beta = 4.0
distance = "dstar"
"""


def _write(tmp_path: Path, text: str, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _load_text(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()) -> Config:
    return load_config(_write(tmp_path, text), overrides)


def _from_text(text: str) -> Config:
    """Parse TOML text the way load_config does a file (no tmp dir needed under hypothesis)."""
    return build(Config, tomllib.loads(text), "")


# ---------------------------------------------------------------- defaults and full files


def test_defaults_load_without_a_file() -> None:
    cfg = load_config()
    assert cfg == Config()
    assert cfg.run == RunConfig() and cfg.edges == EdgeParams()
    assert cfg.run.swarm == "realm" and cfg.run.dt_s == 0.1 and cfg.radio.model == "range+los"
    assert cfg.robots.count == 4 and cfg.robots.starts == [] and cfg.radio.link == []


def test_empty_file_gives_the_defaults(tmp_path: Path) -> None:
    assert _load_text(tmp_path, "") == Config()


def test_every_section_is_read_from_the_file(tmp_path: Path) -> None:
    cfg = _load_text(tmp_path, FULL_TOML)
    assert cfg.run == RunConfig("team-7_b", 42, 0.05, 0.0, True, 1.5, 12.0)
    assert cfg.world == WorldConfig("office", "maps/office.yaml", "")
    assert cfg.robots == RobotsConfig(3, 0.25, 0.8, [[0.0, 0.0], [1.5, 0.0], [0.0, 2.0]], [1.0, -1.0], 1.0)
    assert cfg.lidar == LidarConfig(720, 25.0, 0.01)
    assert cfg.radio == RadioConfig("range", 8.5, 0.1, 0.02, False, [LinkOverride(0, 2, 0.5, 0.2), LinkOverride(1, 2)])
    assert cfg.coverage == CoverageConfig(0.5)
    assert cfg.zenoh == ZenohConfig(
        "client",
        ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"],
        ["tcp/0.0.0.0:7448"],
        False,
        2500,
        "configs/zenoh/tls.json5",
        shared_memory=True,
    )
    assert cfg.edges == EdgeParams(6.0, 9.0, 2.0, 0.4, 1.0, 0.5, 0.1, 3.0, 1.5, "softmin", 2.0, 4.0, "dstar")


def test_integers_given_for_float_fields_become_floats(tmp_path: Path) -> None:
    cfg = _load_text(tmp_path, "[run]\nduration_s = 5\n[robots]\ncount = 1\nstarts = [[1, 2]]\n")
    assert type(cfg.run.duration_s) is float and cfg.run.duration_s == 5.0
    assert all(type(v) is float for v in cfg.robots.starts[0])


def test_config_is_frozen() -> None:
    cfg = load_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.run.seed = 1  # type: ignore[misc]


def test_full_config_round_trips_through_to_toml(tmp_path: Path) -> None:
    cfg = _load_text(tmp_path, FULL_TOML)
    text = to_toml(cfg)
    again = load_config(_write(tmp_path, text, "resolved.toml"))
    assert again == cfg
    assert to_toml(again) == text


def test_default_config_round_trips_through_to_toml(tmp_path: Path) -> None:
    text = to_toml(Config())
    assert set(tomllib.loads(text)) == {f.name for f in dataclasses.fields(Config)}
    assert load_config(_write(tmp_path, text)) == Config()


_path_text = st.text(
    st.characters(codec="utf-8", exclude_categories=("Cs",)),
    max_size=30,
)


@settings(max_examples=100, deadline=None)
@given(map_path=_path_text, endpoints=st.lists(_path_text, max_size=3), seed=st.integers(-(2**63), 2**63 - 1))
def test_to_toml_round_trips_any_strings_and_integers(map_path: str, endpoints: list[str], seed: int) -> None:
    cfg = Config(
        run=RunConfig(seed=seed),
        world=WorldConfig(map=map_path),
        zenoh=ZenohConfig(connect=endpoints, config_file=map_path),
    )
    assert _from_text(to_toml(cfg)) == cfg


@settings(max_examples=100, deadline=None)
@given(
    dt=st.floats(1e-4, 10.0),
    loss=st.floats(0.0, 1.0),
    delay=st.floats(0.0, 60.0),
    anchor=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=2, max_size=2),
)
def test_to_toml_round_trips_any_finite_floats_exactly(
    dt: float, loss: float, delay: float, anchor: list[float]
) -> None:
    cfg = Config(
        run=RunConfig(dt_s=dt),
        robots=RobotsConfig(start_anchor=anchor),
        radio=RadioConfig(loss=loss, delay_s=delay, link=[LinkOverride(0, 1, loss, delay)]),
    )
    assert _from_text(to_toml(cfg)) == cfg


# ---------------------------------------------------------------- strictness


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("[robots]\ncuont = 3\n", "robots.cuont"),
        ("[run]\nseed = 1\nsed = 2\n", "run.sed"),
        ("[robot]\ncount = 3\n", "robot"),
        ("[radio]\nlinks = []\n", "radio.links"),
        ("[[radio.link]]\na = 0\nb = 1\nlos = 0.5\n", "radio.link[0].los"),
        ("[edges]\nk_beta = 1.0\n", "edges.k_beta"),
        ("top_level = 1\n", "top_level"),
    ],
)
def test_unknown_key_or_section_is_an_error_naming_it(tmp_path: Path, text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=rf"unknown key\(s\) {re.escape(named)}(,|;)"):
        _load_text(tmp_path, text)


def test_unknown_key_error_lists_the_allowed_keys(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"allowed: \['count', 'radius_m'"):
        _load_text(tmp_path, "[robots]\ncuont = 3\n")


def test_error_names_the_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "[robots]\ncuont = 3\n")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: "):
        load_config(path)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ('[run]\ndt_s = "0.1"\n', r"run\.dt_s: expected a number, got '0\.1'"),
        ("[run]\ndt_s = true\n", r"run\.dt_s: expected a number, got True"),
        ("[run]\nseed = 1.5\n", r"run\.seed: expected an integer, got 1\.5"),
        ("[run]\nseed = 1.0\n", r"run\.seed: expected an integer, got 1\.0"),
        ("[robots]\ncount = true\n", r"robots\.count: expected an integer, got True"),
        ("[run]\nlockstep = 1\n", r"run\.lockstep: expected true or false, got 1"),
        ('[run]\nlockstep = "yes"\n', r"run\.lockstep: expected true or false"),
        ("[run]\nswarm = 5\n", r"run\.swarm: expected a string, got 5"),
        ('[zenoh]\nconnect = "tcp/1.2.3.4:7447"\n', r"zenoh\.connect: expected a list"),
        ("[zenoh]\nlisten = [1]\n", r"zenoh\.listen\[0\]: expected a string, got 1"),
        ('[robots]\ncount = 1\nstarts = [[0.0, "a"]]\n', r"robots\.starts\[0\]\[1\]: expected a number"),
        ("[robots]\nstarts = [1.0, 2.0]\n", r"robots\.starts\[0\]: expected a list"),
        ("[radio]\nlink = [1]\n", r"radio\.link\[0\]: expected a table"),
        ("[[radio.link]]\na = 0.5\nb = 1\n", r"radio\.link\[0\]\.a: expected an integer"),
        ("[run]\ndt_s = inf\n", r"run\.dt_s: must be finite"),
        ("[run]\ndt_s = nan\n", r"run\.dt_s: must be finite"),
        ("run = 3\n", r"run: expected a table, got 3"),
        ('[edges]\nk_alpha = "big"\n', r"edges\.k_alpha: expected a number"),
    ],
)
def test_wrong_type_is_an_error_naming_the_key(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        _load_text(tmp_path, text)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ('[radio]\nmodel = "wifi"\n', r"radio\.model: must be one of \['range', 'range\+los', 'none'\], got 'wifi'"),
        ('[zenoh]\nmode = "server"\n', r"zenoh\.mode: must be one of"),
        ('[edges]\nfusion = "max"\n', r"edges\.fusion: must be one of \['realm', 'softmin'\]"),
        ('[edges]\ndistance = "euclid"\n', r"edges\.distance: must be one of"),
        ("[radio]\nmodel = 1\n", r"radio\.model: must be one of"),
    ],
)
def test_literal_field_rejects_other_values(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        _load_text(tmp_path, text)


def test_missing_required_link_endpoint_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"radio\.link\[0\].*'b'"):
        _load_text(tmp_path, "[[radio.link]]\na = 0\n")


# ---------------------------------------------------------------- ranges


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("[run]\ndt_s = 0.0\n", r"run\.dt_s: must be > 0"),
        ("[planner]\nend_clearance_m = 0.2\n", r"planner\.end_clearance_m: must be -1 \(off\) or in \[0, planner"),
        ("[planner]\nend_clearance_m = -0.5\n", r"planner\.end_clearance_m: must be -1 \(off\)"),
        ("[run]\ndt_s = -0.1\n", r"run\.dt_s: must be > 0"),
        ("[run]\nduration_s = -1\n", r"run\.duration_s: must be >= 0"),
        ("[run]\nrobot_niceness = 20\n", r"run\.robot_niceness: must be an integer in \[0, 19\], got 20"),
        ("[run]\nlockstep_timeout_s = 0\n", r"run\.lockstep_timeout_s: must be > 0"),
        ('[run]\nswarm = "a/b"\n', r"swarm name 'a/b'"),
        ('[run]\nswarm = ""\n', r"swarm name ''"),
        ('[run]\nswarm = "realm*"\n', r"swarm name 'realm\*'"),
        ('[run]\nswarm = "realm\\n"\n', r"swarm name 'realm\\n'"),
        ("[radio]\nloss = 1.01\n", r"radio\.loss: must be in \[0, 1\], got 1\.01"),
        ("[radio]\nloss = -0.01\n", r"radio\.loss: must be in \[0, 1\]"),
        ("[[radio.link]]\na = 0\nb = 1\nloss = 2.0\n", r"radio\.link\[0\]\.loss: must be in \[0, 1\], got 2\.0"),
        ("[radio]\ndelay_s = -0.1\n", r"radio\.delay_s: must be in \[0, 60\]"),
        ("[radio]\ndelay_s = 61.0\n", r"radio\.delay_s: must be in \[0, 60\]"),
        ("[[radio.link]]\na = 0\nb = 1\n[[radio.link]]\na = 1\nb = 2\ndelay_s = -1.0\n", r"radio\.link\[1\]\.delay_s"),
        ("[[radio.link]]\na = 0\nb = 1\ndelay_s = 120.0\n", r"radio\.link\[0\]\.delay_s: must be in \[0, 60\]"),
        ("[radio]\ncomm_range_m = 0\n", r"radio\.comm_range_m: must be > 0"),
        ("[robots]\ncount = 0\n", r"robots\.count: must be in \[1, 256\], got 0"),
        ("[robots]\ncount = 257\n", r"robots\.count: must be in \[1, 256\]"),
        ("[robots]\ncount = 3\nstarts = [[0.0, 0.0], [1.0, 0.0]]\n", r"robots\.starts: expected 3 \[x, y\] pairs"),
        ("[robots]\ncount = 2\nstarts = [[0.0, 0.0], [1.0]]\n", r"robots\.starts: expected 2 \[x, y\] pairs"),
        ("[robots]\ncount = 1\nstarts = [[0.0, 0.0, 0.0]]\n", r"robots\.starts: expected 1 \[x, y\] pairs"),
        ("[robots]\nstart_anchor = [1.0]\n", r"robots\.start_anchor: expected \[x, y\]"),
        ("[robots]\nradius_m = 0\n", r"robots\.radius_m: must be > 0"),
        ("[lidar]\nbeams = 7\n", r"lidar\.beams: must be in \[8, 8192\], got 7"),
        ("[lidar]\nbeams = 8193\n", r"lidar\.beams: must be in \[8, 8192\]"),
        ("[lidar]\nnoise_std_m = -0.1\n", r"lidar\.noise_std_m: must be >= 0"),
        ("[coverage]\ncell_m = 0\n", r"coverage\.cell_m: must be > 0"),
        ("[zenoh]\nlease_ms = 99\n", r"zenoh\.lease_ms: must be in \[100, 600000\], got 99"),
        ('[world]\nmap = "a.yaml"\nfile = "b.toml"\n', r"world: give only one of world\.map and world\.file"),
    ],
)
def test_invalid_value_is_an_error_naming_the_key(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        _load_text(tmp_path, text)


@pytest.mark.parametrize(
    "text",
    [
        "[run]\nduration_s = 0\n",
        "[radio]\nloss = 1.0\ndelay_s = 60.0\n",
        "[radio]\nloss = 0.0\n",
        "[lidar]\nbeams = 8\n",
        "[lidar]\nbeams = 8192\n",
        "[robots]\ncount = 256\n",
        "[zenoh]\nlease_ms = 100\n",
        '[world]\nbuiltin = "x"\nmap = "a.yaml"\n',
        '[run]\nswarm = "' + "a" * 64 + '"\n',
    ],
)
def test_boundary_values_are_accepted(tmp_path: Path, text: str) -> None:
    _load_text(tmp_path, text)


def test_swarm_name_longer_than_64_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="swarm name"):
        _load_text(tmp_path, '[run]\nswarm = "' + "a" * 65 + '"\n')


# ---------------------------------------------------------------- the [edges] section reaches EdgeParams


def test_edges_section_builds_edge_params(tmp_path: Path) -> None:
    cfg = _load_text(tmp_path, '[edges]\ncomm_min_m = 3.0\ncomm_max_m = 5.0\nfusion = "softmin"\n')
    assert isinstance(cfg.edges, EdgeParams)
    assert cfg.edges == EdgeParams(comm_min_m=3.0, comm_max_m=5.0, fusion="softmin")


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("[edges]\ncomm_min_m = 15.0\n", r"comm_min_m/comm_max_m: need 0 <= comm_min_m < comm_max_m"),
        ("[edges]\ncoll_min_m = -0.1\n", r"coll_min_m/coll_max_m"),
        ("[edges]\nlos_min = 4.0\nlos_max = 4.0\n", r"los_min/los_max"),
        ("[edges]\nk_s = 0.0\n", r"k_s: must be > 0"),
        ("[edges]\nsoftmin_beta = -1.0\n", r"softmin_beta: must be > 0"),
        ("[edges]\nfusion_c = -0.5\n", r"fusion_c: must be >= 0"),
    ],
)
def test_edge_params_validation_surfaces_as_config_error_naming_the_file(
    tmp_path: Path, text: str, pattern: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ")


def test_edge_params_error_from_override_names_config(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^config: k_alpha: must be > 0"):
        load_config(None, ["edges.k_alpha=0"])


# ---------------------------------------------------------------- --set overrides


@pytest.mark.parametrize(
    ("override", "section", "key", "expected"),
    [
        ("run.seed=7", "run", "seed", 7),
        ("run.dt_s=0.25", "run", "dt_s", 0.25),
        ("run.duration_s=5", "run", "duration_s", 5.0),
        ("run.lockstep=true", "run", "lockstep", True),
        ("radio.filter=false", "radio", "filter", False),
        ('run.swarm="blue"', "run", "swarm", "blue"),
        ("run.swarm=blue", "run", "swarm", "blue"),  # bare word falls back to a string
        ("radio.model=range", "radio", "model", "range"),
        ("radio.model=range+los", "radio", "model", "range+los"),
        ("edges.fusion=softmin", "edges", "fusion", "softmin"),
        ("world.map=maps/office.yaml", "world", "map", "maps/office.yaml"),
        ("world.map=", "world", "map", ""),
        ('zenoh.connect=["tcp/a:1", "tcp/b:2"]', "zenoh", "connect", ["tcp/a:1", "tcp/b:2"]),
        ("robots.start_anchor=[1, -2.5]", "robots", "start_anchor", [1.0, -2.5]),
        (" run.seed = 9", "run", "seed", 9),
        ("lidar.beams=1_024", "lidar", "beams", 1024),
    ],
)
def test_set_override_is_parsed_as_a_toml_value(override: str, section: str, key: str, expected: object) -> None:
    cfg = load_config(None, [override])
    value = getattr(getattr(cfg, section), key)
    assert value == expected and type(value) is type(expected)


def test_set_overrides_apply_on_top_of_the_file_in_order(tmp_path: Path) -> None:
    path = _write(tmp_path, FULL_TOML)
    cfg = load_config(path, ["run.seed=1", "run.seed=2", "lidar.beams=90", "radio.loss=0.3"])
    assert cfg.run.seed == 2 and cfg.lidar.beams == 90 and cfg.radio.loss == 0.3
    assert cfg.run.swarm == "team-7_b"  # untouched keys keep the file's values
    assert cfg.radio.link == [LinkOverride(0, 2, 0.5, 0.2), LinkOverride(1, 2)]


def test_set_override_can_replace_nested_link_tables(tmp_path: Path) -> None:
    path = _write(tmp_path, FULL_TOML)
    cfg = load_config(path, ["radio.link=[{a = 3, b = 4, loss = 0.25}]"])
    assert cfg.radio.link == [LinkOverride(3, 4, 0.25, 0.0)]


def test_set_override_creates_a_missing_section() -> None:
    assert load_config(None, ["coverage.cell_m=1.0"]).coverage.cell_m == 1.0


@pytest.mark.parametrize(
    ("override", "pattern"),
    [
        ("robots", r"--set 'robots': expected section\.key=value"),
        ("robots.count", r"--set 'robots\.count': expected section\.key=value"),
        ("a.b.c=1", r"--set 'a\.b\.c=1': expected section\.key=value"),
        ("count=3", r"--set 'count=3': expected section\.key=value"),
        (".count=3", r"expected section\.key=value"),
        ("robots.=3", r"expected section\.key=value"),
        ("=3", r"expected section\.key=value"),
    ],
)
def test_malformed_set_is_an_error_quoting_it(override: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        load_config(None, [override])


@pytest.mark.parametrize(
    ("override", "pattern"),
    [
        ("robots.cuont=3", r"unknown key\(s\) robots\.cuont\b"),
        ("nosuch.key=1", r"unknown key\(s\) nosuch\b"),
        ("robots.count=three", r"robots\.count: expected an integer, got 'three'"),
        ("robots.count=3.0", r"robots\.count: expected an integer, got 3\.0"),
        ("run.lockstep=yes", r"run\.lockstep: expected true or false, got 'yes'"),
        ("radio.model=wifi", r"radio\.model: must be one of .* got 'wifi'"),
        ("run.dt_s=0", r"run\.dt_s: must be > 0"),
        ("radio.loss=1.5", r"radio\.loss: must be in \[0, 1\]"),
        ("run.swarm=a/b", r"swarm name 'a/b'"),
    ],
)
def test_bad_set_value_is_an_error_naming_the_key(override: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        load_config(None, [override])


def test_set_into_a_non_table_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--set 'run\.seed=1': run is not a section"):
        load_config(_write(tmp_path, "run = 3\n"), ["run.seed=1"])


# ---------------------------------------------------------------- unreadable and malformed files


def test_missing_file_is_an_error_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot read config") as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_directory_instead_of_file_is_an_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config") as info:
        load_config(tmp_path)
    assert str(info.value).startswith(str(tmp_path))


@pytest.mark.parametrize(
    "text",
    ["[run\nseed = 1\n", "[run]\nseed = \n", "[run]\nseed = 1\nseed = 2\n", "[run]\n[run]\n", "x = [1,\n"],
)
def test_bad_toml_is_an_error_naming_the_file(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, text, "broken.toml")
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML") as info:
        load_config(path)
    assert str(info.value).startswith(str(path))


def test_non_utf8_file_is_an_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[world]\nmap = "caf\xe9"\n')
    with pytest.raises(ConfigError, match=r"latin1\.toml: not valid TOML"):
        load_config(path)


def test_config_error_is_a_value_error() -> None:
    assert issubclass(ConfigError, ValueError)
