import numpy as np
import pytest

from uvsopt.errors import ScenarioError
from uvsopt.scenario import list_scenarios, load_scenario, parse_override


def test_shipped_scenarios_all_load():
    names = list_scenarios()
    assert "broyden_wam4" in names
    for name in names:
        cfg = load_scenario(name)
        assert cfg["name"] == name


def test_override_dotted_keys_with_toml_values():
    cfg = load_scenario("broyden_wam4", ["camera.fx=480", "camera.mount_rpy=[0.05,-0.04,0.1]",
                                         "controller.gain=0.5", "tracker.outlier_types=['swap']"])
    assert cfg["camera"]["fx"] == 480.0 and isinstance(cfg["camera"]["fx"], float)
    assert cfg["camera"]["mount_rpy"] == [0.05, -0.04, 0.1]
    assert cfg["controller"]["gain"] == 0.5
    assert cfg["tracker"]["outlier_types"] == ["swap"]


def test_bare_word_override_is_a_string():
    assert parse_override("robot.model=puma560") == (["robot", "model"], "puma560")


@pytest.mark.parametrize("item, match", [
    ("camera.fxx=480", "unknown scenario key 'camera.fxx'"),
    ("bogus=1", "unknown scenario key 'bogus'"),
    ("camera.fx='wide'", "camera.fx must be a number, got string"),
    ("camera.width=640.5", "camera.width must be an integer"),
    ("controller.max_steps=true", "controller.max_steps must be an integer"),
    ("camera.mount_rpy=[0, 'a', 0]", r"camera.mount_rpy\[1\] must be a number"),
    ("camera=3", "camera must be a table"),
    ("noequals", "key=value"),
])
def test_bad_overrides_name_the_key(item, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("broyden_wam4", [item])


def test_scenario_error_is_a_value_error():
    with pytest.raises(ValueError):
        load_scenario("broyden_wam4", ["camera.fxx=1"])


def test_unknown_scenario_lists_shipped(tmp_path):
    with pytest.raises(ScenarioError, match="shipped: .*broyden_wam4"):
        load_scenario("no_such_scenario")


def test_wrong_type_in_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[tracker]\nnoise_px = "loud"\n')
    with pytest.raises(ScenarioError, match="tracker.noise_px must be a number"):
        load_scenario(p)
    p.write_text('kind = "dance"\n')
    with pytest.raises(ScenarioError, match="kind must be one of"):
        load_scenario(p)
    p.write_text("[[obstacles]]\nshape = 'triangle'\nsize = 'big'\n")
    with pytest.raises(ScenarioError, match=r"obstacles\[0\].size must be a number"):
        load_scenario(p)


def test_invalid_toml_names_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[camera\nfx = 1")
    with pytest.raises(ScenarioError, match="broken.toml: not valid TOML"):
        load_scenario(p)


def test_obstacle_list_gets_defaults(tmp_path):
    p = tmp_path / "o.toml"
    p.write_text("[[obstacles]]\nshape = 'triangle'\ntracked = [0, 1, 2]\n")
    cfg = load_scenario(p)
    assert cfg["obstacles"][0]["size"] == pytest.approx(0.1)
    assert cfg["obstacles"][0]["tracked"] == [0, 1, 2]
    assert np.isclose(cfg["obstacles"][0]["center"], [0.0, 0.0, 0.3]).all()


def test_the_scenario_kinds_are_the_runners():
    from uvsopt.runners import RUNNERS
    from uvsopt.scenario import KINDS

    assert sorted(KINDS) == sorted(RUNNERS)


def test_moved_names_still_load_from_scenario_with_a_warning():
    import pytest

    import uvsopt.run
    import uvsopt.scenario
    import uvsopt.sim.setup

    with pytest.warns(DeprecationWarning, match="uvsopt.sim.setup.build_world"):
        assert uvsopt.scenario.build_world is uvsopt.sim.setup.build_world
    with pytest.warns(DeprecationWarning, match="uvsopt.run.run_scenario"):
        assert uvsopt.scenario.run_scenario is uvsopt.run.run_scenario
