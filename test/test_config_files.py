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
