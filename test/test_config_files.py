"""The shipped config/*.yaml files state the nodes' defaults: a user who starts a node with
`--params-file config/<node>.yaml` gets the same behaviour as one who starts it without, and as
the offline evaluation (which uses the dataclass defaults)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from radar_lidar_loc.config import config_to_dict

CONFIG = Path(__file__).resolve().parents[1] / "config"


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _node_classes():
    from radar_lidar_loc.ros.global_localizer_node import GlobalLocalizerNodeConfig
    from radar_lidar_loc.ros.map_server_node import MapServerConfig
    from radar_lidar_loc.ros.tracker_node import TrackerNodeConfig

    return {"tracker": TrackerNodeConfig, "global_localizer": GlobalLocalizerNodeConfig, "map_server": MapServerConfig}


@pytest.mark.parametrize("node", ["tracker", "global_localizer", "map_server"])
def test_shipped_yaml_states_the_defaults(node):
    params = yaml.safe_load((CONFIG / f"{node}.yaml").read_text())[node]["ros__parameters"]
    cls = _node_classes()[node]
    # map_dir has no usable default (global_localizer and map_server require one): the yaml leaves it "".
    required = {"map_dir": "MAP"} if node != "tracker" else {}
    defaults = _flatten(config_to_dict(cls(**required)))
    params = {k: v for k, v in params.items() if k not in required}
    unknown = sorted(set(params) - set(defaults))
    assert not unknown, f"config/{node}.yaml names parameters the node does not have: {unknown}"
    differ = {k: (v, defaults[k]) for k, v in params.items() if v != pytest.approx(defaults[k]) and v != defaults[k]}
    assert not differ, f"config/{node}.yaml differs from the defaults (yaml, default): {differ}"


@pytest.mark.parametrize("node", ["tracker", "global_localizer", "map_server"])
def test_config_dump_prints_every_parameter_with_its_default(node, capsys):
    """`rll config dump NODE`: a params file with every parameter the node declares, at its
    default, with the description its config's docstring gives; the shipped YAML's names are among them."""
    from radar_lidar_loc.cli import main
    from radar_lidar_loc.config import flatten_fields

    assert main(["config", "dump", node]) == 0
    text = capsys.readouterr().out
    dumped = yaml.safe_load(text)[node]["ros__parameters"]
    cls = _node_classes()[node]
    fields = {name: default for name, default, _t in flatten_fields(cls)}
    assert set(dumped) == set(fields)
    for name, default in fields.items():
        want = list(default) if isinstance(default, tuple) else default
        assert dumped[name] == want, name
    # Descriptions come from the config dataclasses' docstrings (`name: text` entries).
    if node == "tracker":
        line = next(x for x in text.splitlines() if x.strip().startswith("localizer.min_confidence:"))
        assert "normalised entropy" in line, line
    shipped = yaml.safe_load((CONFIG / f"{node}.yaml").read_text())[node]["ros__parameters"]
    assert set(shipped) <= set(dumped)


def test_a_tracker_params_file_as_it_is_configures_the_offline_localizer(tmp_path):
    """`rll eval tracking --config` reads the tracker's params file as shipped (its `localizer.*`
    parameters; the node-only ones are not the localizer's) or a plain mapping of the fields."""
    from radar_lidar_loc.config import load_config, section_of_params_file
    from radar_lidar_loc.errors import BadInputError
    from radar_lidar_loc.tracking.localizer import LocalizerConfig

    assert load_config(LocalizerConfig, section_of_params_file(CONFIG / "tracker.yaml", "localizer")) == LocalizerConfig()
    params = yaml.safe_load((CONFIG / "tracker.yaml").read_text())
    params["tracker"]["ros__parameters"].update({"localizer.health.lost_after_failures": 5,
                                                 "localizer.matcher.search_px": 10, "radar.layout": "mulran"})
    f = tmp_path / "mine.yaml"
    f.write_text(yaml.safe_dump(params))
    cfg = load_config(LocalizerConfig, section_of_params_file(f, "localizer"))
    assert cfg.health.lost_after_failures == 5 and cfg.matcher.search_px == 10 and cfg.method == "shared_embedding"
    plain = tmp_path / "plain.yaml"
    plain.write_text("health: {lost_after_failures: 4}\n")
    assert load_config(LocalizerConfig, section_of_params_file(plain, "localizer")).health.lost_after_failures == 4
    params["tracker"]["ros__parameters"]["localizer.health.lost_afterr"] = 1
    f.write_text(yaml.safe_dump(params))
    with pytest.raises(BadInputError, match="health.lost_afterr"):
        load_config(LocalizerConfig, section_of_params_file(f, "localizer"))
    two = tmp_path / "two.yaml"
    two.write_text(yaml.safe_dump({"tracker": {"ros__parameters": {}}, "map_server": {"ros__parameters": {}}}))
    with pytest.raises(BadInputError, match="2 nodes"):
        section_of_params_file(two, "localizer")
