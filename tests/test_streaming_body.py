"""Body configuration: the example file, defaults, overrides, and errors that name the key."""

from pathlib import Path

import numpy as np
import pytest

from wsnmocap.hybrid import RecoverySettings, parse_strategy, strategy_name
from wsnmocap.joints import Joint
from wsnmocap.simulation import PAPER_PLATFORM
from wsnmocap.streaming import (
    BodyConfig,
    BodyConfigError,
    EstimatorConfig,
    NodeConfig,
    Receiver,
    ReceiverSettings,
    SensorConfig,
    arm_body,
    load_body,
    parse_body,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "body-arm.toml"

MINIMAL = """
[[nodes]]
id = 1
segment = "humerus"
"""


def toml(extra_top: str = "", node_extra: str = "", second: bool = True, joints: bool = True) -> str:
    text = extra_top + "\n[[nodes]]\nid = 1\nsegment = \"humerus\"\n" + node_extra
    if second:
        text += "\n[[nodes]]\nid = 2\nsegment = \"forearm\"\n"
    if joints:
        text += '\n[[joints]]\nname = "elbow"\nparent = "humerus"\nchild = "forearm"\n'
    return text


def test_example_file_is_the_papers_arm():
    body = load_body(EXAMPLE)
    assert body.name == "right arm" and body.rate == 50.0 and body.samples_per_packet == 6 and body.dt == 0.02
    assert body.segments == ("humerus", "forearm")
    assert body.joints == (Joint("elbow", "humerus", "forearm"),)
    h, f = body.node(1), body.node(2)
    assert h.segment == "humerus" and f.segment == "forearm" and body.node(3) is None
    assert body.node_for_segment("forearm") is f
    # Datasheet units in the file give exactly the simulator's platform.
    assert h.sensors == f.sensors
    assert np.allclose(h.sensors.scale, SensorConfig.from_sensor_set(PAPER_PLATFORM).scale, rtol=1e-15, atol=0)
    assert h.sensors.gyr_full_scale == pytest.approx(PAPER_PLATFORM.gyr.full_scale)
    assert h.estimator.strategy == "slerp" and f.estimator.strategy == "interp+slerp"
    assert h.estimator.filter_options == {"beta": 0.1} == f.estimator.filter_options
    assert h.estimator.settings == RecoverySettings(rho=4, tau=1, gap_output="hold")
    assert body.receiver == ReceiverSettings(reorder_packets=4, reorder_timeout=0.05, resync_after=30.0, jump_tolerance=2.0)
    rx = Receiver(body)
    assert rx.node_ids == (1, 2) and rx.estimator(2).strategy == strategy_name(parse_strategy("interp+slerp"))


def test_minimal_file_takes_every_default():
    body = parse_body(MINIMAL)
    assert body.rate == 50.0 and body.samples_per_packet == 6 and body.joints == ()
    n = body.node(1)
    assert n.sensors == SensorConfig() and n.estimator == EstimatorConfig()
    assert body.receiver == ReceiverSettings()
    assert arm_body().nodes[0].estimator == EstimatorConfig()


def test_per_node_overrides_merge_with_the_defaults():
    text = toml(
        extra_top="""
[estimator]
filter = "madgwick"
strategy = "slerp"
[estimator.filter_options]
beta = 0.05
[estimator.recovery]
rho = 2
gap_output = "predict"
[sensors]
gyr_full_scale_dps = 2000
gyr_lsb_mdps = 70
""",
        node_extra="""
[nodes.estimator]
filter = "ekf"
strategy = "ekf+slerp"
[nodes.estimator.recovery]
tau = 3
[nodes.sensors]
acc_lsb = 0.02
""",
    )
    body = parse_body(text)
    h, f = body.node(1), body.node(2)
    assert h.estimator.filter == "ekf" and h.estimator.filter_options == {}  # a new filter drops the old options
    assert h.estimator.settings == RecoverySettings(rho=2, tau=3, gap_output="predict")
    assert f.estimator.filter == "madgwick" and f.estimator.filter_options == {"beta": 0.05}
    assert f.estimator.settings == RecoverySettings(rho=2, gap_output="predict")
    assert h.sensors.gyr_lsb == pytest.approx((70e-3 * np.pi / 180,) * 3)
    assert h.sensors.gyr_full_scale == pytest.approx(2000 * np.pi / 180)
    assert h.sensors.acc_lsb == (0.02,) * 3 and f.sensors.acc_lsb == SensorConfig().acc_lsb
    est = h.estimator.build()
    assert type(est.filter).__name__ == "EKF" and est.strategy == strategy_name(parse_strategy("ekf+slerp"))


@pytest.mark.parametrize(
    "text,key",
    [
        (toml(extra_top="colour = 3"), "colour"),
        (toml(extra_top="[estimator]\nfilterr = 'ekf'"), "estimator.filterr"),
        (toml(extra_top="[estimator.recovery]\nrho = 0"), "estimator.recovery.rho"),
        (toml(extra_top="[estimator.recovery]\nmu = 1"), "estimator.recovery.mu"),
        (toml(extra_top="[estimator]\nstrategy = 'magic'"), "estimator"),
        (toml(extra_top="[estimator]\nfilter = 'kalman'"), "estimator"),
        (toml(extra_top="[estimator]\nstrategy = 'ekf'"), "estimator"),
        (toml(extra_top="[estimator.filter_options]\ngain = 3"), "estimator"),
        (toml(extra_top="[sensors]\ngyr_lsb = 1e-4\ngyr_lsb_mdps = 8.75"), "sensors.gyr_lsb_mdps"),
        (toml(extra_top="[sensors]\nacc_lsb_mg = -1"), "sensors.acc_lsb_mg"),
        (toml(extra_top="[sensors]\nmag_gain_lsb_per_gauss = [1100, 980]"), "sensors.mag_gain_lsb_per_gauss"),
        (toml(extra_top="[sensors]\ngyr_full_scale_dps = [1, 2, 3]"), "sensors.gyr_full_scale_dps"),
        (toml(extra_top="[sensors]\nbits = 12"), "sensors.bits"),
        (toml(extra_top="[receiver]\nreorder_packets = -1"), "receiver.reorder_packets"),
        (toml(extra_top="[receiver]\nreorder_timeout = 0"), "receiver.reorder_timeout"),
        (toml(extra_top="[receiver]\nwindow = 3"), "receiver.window"),
        (toml(extra_top="rate = 0"), "rate"),
        (toml(extra_top="rate = 'fast'"), "rate"),
        (toml(extra_top="samples_per_packet = 7"), "samples_per_packet"),
        (toml(node_extra="colour = 1"), "nodes[0].colour"),
        (toml(node_extra="[nodes.sensors]\ngyr_lsb = 0"), "nodes[0].sensors.gyr_lsb"),
        (toml(node_extra="[nodes.estimator]\nstrategy = 'ekf'"), "nodes[0].estimator"),
        ("[[nodes]]\nsegment = 'humerus'", "nodes[0].id"),
        ("[[nodes]]\nid = 1", "nodes[0].segment"),
        ("[[nodes]]\nid = 300\nsegment = 'humerus'", "nodes[0].id"),
        ("[[nodes]]\nid = 1\nsegment = '9lives'", "nodes[0].segment"),
        ("[[nodes]]\nid = 1\nsegment = 'a'\n[[nodes]]\nid = 1\nsegment = 'b'", "nodes"),
        ("[[nodes]]\nid = 1\nsegment = 'a'\n[[nodes]]\nid = 2\nsegment = 'a'", "nodes"),
        ("name = 'x'", "nodes"),
        ("nodes = 3", "nodes"),
        (toml(second=False), "joints"),
        (toml(joints=False) + "[[joints]]\nname = 'elbow'\nparent = 'humerus'", "joints[0].child"),
        (toml(joints=False) + "[[joints]]\nname = 'e'\nparent = 'humerus'\nchild = 'humerus'", "joints"),
        (toml(joints=False) + "[[joints]]\nname = 'e'\nparent = 'humerus'\nchild = 'forearm'\nangle = 1", "joints[0].angle"),
        (toml(node_extra="full_scale = {gyro = 300, acc = 16, mag = 1.3}"), "nodes[0].full_scale.gyro"),
        (toml(node_extra="full_scale = {gyro = 2000, acc = 'x'}"), "nodes[0].full_scale.acc"),
        (toml(node_extra="full_scale = {gyro = 2000, mag = 9}"), "nodes[0].full_scale.mag"),
        (toml(node_extra="full_scale = {gyr = 2000}"), "nodes[0].full_scale"),
        (toml(node_extra="full_scale = 16"), "nodes[0].full_scale"),
        (toml(node_extra="full_scale = {acc = 16}\n[nodes.sensors]\nacc_lsb_mg = 12"), "nodes[0].full_scale"),
        (toml(extra_top="wire = {format = 'v3'}"), "wire.format"),
        (toml(extra_top="wire = {format = 'v2', history = 11}"), "wire.history"),
        (toml(extra_top="wire = {format = 'v2', history = 3}"), "wire.history"),
        (toml(extra_top="wire = {format = 'v2', bits = 12}"), "wire.bits"),
        (toml(extra_top="wire = 'v2'"), "wire"),
    ],
)
def test_errors_name_the_key(text, key):
    with pytest.raises(BodyConfigError) as ei:
        parse_body(text, "body.toml")
    msg = str(ei.value)
    assert msg.startswith(f"body.toml: {key}"), msg
    assert isinstance(ei.value, ValueError)


def test_invalid_toml_and_unreadable_file(tmp_path):
    with pytest.raises(BodyConfigError, match="b.toml: invalid TOML"):
        parse_body("[[nodes]\nid=1", "b.toml")
    with pytest.raises(BodyConfigError, match="cannot read"):
        load_body(tmp_path / "missing.toml")
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(BodyConfigError, match="cannot read"):
        load_body(p)
    with pytest.raises(BodyConfigError):
        parse_body(b"bytes")


def test_dataclass_checks():
    n = NodeConfig(1, "humerus")
    with pytest.raises(ValueError, match="nodes"):
        BodyConfig(nodes=())
    with pytest.raises(ValueError, match="no node's segment"):
        BodyConfig(nodes=(n,), joints=(Joint("elbow", "humerus", "forearm"),))
    with pytest.raises(ValueError, match="history_packets"):
        ReceiverSettings(reorder_packets=10, history_packets=10)
    with pytest.raises(ValueError, match="jump_tolerance"):
        ReceiverSettings(jump_tolerance=-1)
    assert ReceiverSettings(jump_tolerance=None, reorder_timeout=None).jump_tolerance is None
    with pytest.raises(ValueError, match="filter_options"):
        EstimatorConfig(filter_options={"nope": 1})
    with pytest.raises(ValueError, match="node_id"):
        NodeConfig(-1, "humerus")
    assert arm_body(5, 6).node(6).segment == "forearm"


def test_full_scale_sets_the_nodes_scaling_from_the_datasheet_and_wire_the_format():
    from wsnmocap.node.ranges import FullScale
    from wsnmocap.streaming.body import body_from_dict, body_to_dict

    b = parse_body(toml(extra_top="wire = {format = 'v2', history = 5}",
                        node_extra="full_scale = {gyro = 2000, acc = 16, mag = 8.1}"))
    h, f = b.nodes
    fs = FullScale(gyro=2000, acc=16, mag=8.1)
    assert h.sensors == SensorConfig(fs.gyr_lsb, fs.acc_lsb, fs.mag_lsb, *fs.limits)
    assert h.sensors.acc_lsb == pytest.approx((12e-3 * 9.80665,) * 3) and h.sensors.mag_lsb == pytest.approx((100 / 230, 100 / 230, 100 / 205))
    assert f.sensors == SensorConfig() and b.wire_format == "v2"
    assert parse_body(toml(node_extra="full_scale = {}")).nodes[0].sensors == SensorConfig()  # the datasheet defaults = the paper's
    assert parse_body(toml()).wire_format == "v1"
    again = body_from_dict(body_to_dict(b))
    assert again.nodes == b.nodes and again.wire_format == "v2"
    assert "wire" not in body_to_dict(arm_body())
