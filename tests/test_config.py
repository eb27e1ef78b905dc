"""The configuration contract: defaults, partial files, overrides, and errors that name the key."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ipecd import config, resources
from ipecd.errors import ConfigError

SHIPPED = Path(__file__).resolve().parents[1] / "config" / "ipecd.yaml"


def test_shipped_file_equals_the_declared_defaults():
    # config/ipecd.yaml documents the defaults; if the two drift apart one of them is lying
    assert config.load(SHIPPED) == config.Config()
    assert config.load(resources.default_config_path()) == config.Config()


def test_contract_keys_and_defaults():
    cfg = config.Config()
    assert cfg.name == "robot1" and cfg.key_prefix == "ipecd/robot1"
    assert (cfg.can.interface, cfg.can.channel) == ("socketcan", "vcan0")
    assert (cfg.can.ids.sync, cfg.can.ids.robot, cfg.can.ids.trailer, cfg.can.ids.joint) == (0x80, 0x181, 0x182, 0x183)
    assert cfg.sync.produce is True and cfg.sync.rate_hz == 100.0
    assert (cfg.robot.wheelbase_m, cfg.robot.wheel_radius_m, cfg.robot.ticks_per_rev) == (0.340, 0.075, 8000)
    assert cfg.trailer == cfg.robot
    assert (cfg.hitch.offset_m, cfg.hitch.link_length_m) == (0.300, 0.500)
    assert (cfg.joint.bits, cfg.joint.zero, cfg.joint.direction) == (14, 0, 1)
    assert cfg.estimator.method == "ipec"
    assert (cfg.zenoh.mode, cfg.zenoh.connect, cfg.zenoh.listen, cfg.zenoh.multicast_scouting) == ("peer", [], [], True)


def test_partial_file_keeps_other_defaults(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("robot: {wheelbase_m: 0.5}\njoint: {bits: 12, zero: 4095, direction: -1}\n")
    cfg = config.load(f)
    assert cfg.robot.wheelbase_m == 0.5 and cfg.robot.wheel_radius_m == 0.075
    assert (cfg.joint.bits, cfg.joint.zero, cfg.joint.direction) == (12, 4095, -1)
    assert cfg.trailer.wheelbase_m == 0.340


def test_integers_accepted_for_numbers_and_empty_file(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("sync: {rate_hz: 1000}\n")
    assert config.load(f).sync.rate_hz == 1000.0
    f.write_text("")
    assert config.load(f) == config.Config()


@pytest.mark.parametrize("text, message", [
    ("robot: {wheelbase_m: -0.3}", "robot.wheelbase_m: -0.3 is not > 0"),
    ("robt: {}", "robt: unknown key"),
    ("robot: {wheelbase: 0.3}", "robot.wheelbase: unknown key"),
    ("sync: {produce: yes please}", "sync.produce: 'yes please' is not a boolean"),
    ("sync: {rate_hz: fast}", "sync.rate_hz: 'fast' is not a number"),
    ("robot: {ticks_per_rev: 8000.5}", "robot.ticks_per_rev: 8000.5 is not an integer (it takes a whole number, "
                                       "without a fraction)"),
    # integers and lists had no word of how to write them, unlike numbers written as text
    ("robot: {ticks_per_rev: 8000.0}", "robot.ticks_per_rev: 8000.0 is not an integer (write 8000, without the '.')"),
    ("zenoh: {listen: 'tcp/0.0.0.0:7447'}", "zenoh.listen: 'tcp/0.0.0.0:7447' is not a list of strings (write it "
                                            "as a list: [tcp/0.0.0.0:7447])"),
    ("zenoh: {connect: 'tcp/192.0.2.1:7447, tcp/192.0.2.2:7447'}", "(write it as a list: [tcp/192.0.2.1:7447, "
                                                                   "tcp/192.0.2.2:7447])"),
    ("zenoh: {connect: null}", "zenoh.connect: None is not a list of strings (write [] for none)"),
    ("robot: {ticks_per_rev: true}", "robot.ticks_per_rev: True is not an integer"),
    ("joint: {direction: 2}", "joint.direction: 2 is not one of 1, -1"),
    ("joint: {bits: 10, zero: 1024}", "joint.zero: 1024 is not < 2^joint.bits = 1024"),
    ("estimator: {method: kalman}", "estimator.method: 'kalman' is not one of 'ipec', 'ipec-1994', 'dead-reckoning'"),
    ("can: {ids: {sync: 0x800}}", "can.ids.sync: 0x800 is not <= 0x7FF"),
    ("can: {ids: {robot: 0x182}}", "can.ids.robot: 0x182 is already used by can.ids.trailer (its default)"),
    ("can: {ids: {sync: 0x181}}", "can.ids.sync: 0x181 is already used by can.ids.robot (its default)"),
    ("can: {ids: {robot: 0x190, joint: 0x190}}", "can.ids.joint: 0x190 is already used by can.ids.robot: give each"),
    ("sync: {timer: bcm}", "sync.timer: 'bcm' is not one of 'daemon', 'kernel'"),
    ("{can: {interface: udp_multicast, channel: 239.74.163.2}, sync: {timer: kernel}}",
     "sync.timer: 'kernel' needs can.interface 'socketcan' (the kernel's CAN broadcast manager); "
     "'udp_multicast' has none"),
    ("sync: {timer: kernel, produce: false}", "sync.timer: 'kernel' keeps the daemon's SYNC schedule, and "
                                             "sync.produce is false"),
    ("zenoh: {connect: tcp/1.2.3.4:7447}", "zenoh.connect: 'tcp/1.2.3.4:7447' is not a list of strings"),
    ("name: robot/1", "name: 'robot/1' does not match"),
    ("robot: 3", "robot: 3 is not a mapping of keys"),
    ("- a\n- b", "the configuration: ['a', 'b'] is not a mapping of keys"),
])
def test_errors_name_the_key_the_value_and_the_expectation(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text + "\n")
    with pytest.raises(ConfigError) as info:
        config.load(f, daemon=True)
    assert message in str(info.value)
    assert str(f) in str(info.value)


@pytest.mark.parametrize("can, said", [
    ({"channel": ""}, "can.channel: '' is empty"),
    ({"channel": "  "}, "can.channel: '  ' is empty"),
    ({"channel": "vcan0/x"}, "can.channel: 'vcan0/x' is not a Linux network interface name"),
    ({"channel": "can 0"}, "can.channel: 'can 0' is not a Linux network interface name"),
    ({"channel": ".."}, "can.channel: '..' is not a Linux network interface name"),
    ({"channel": "a-sixteen-bytes!"}, "can.channel: 'a-sixteen-bytes!' is not a Linux network interface name"),
    ({"interface": "udp_multicast"}, "can.channel: 'vcan0' (the default) is not an IP multicast address"),
    ({"interface": "udp_multicast", "channel": "192.0.2.1"}, "can.channel: '192.0.2.1' is not an IP multicast"),
    ({"interface": "virtual", "channel": ""}, "can.channel: '' is empty"),
])
def test_a_channel_the_interface_cannot_open_is_refused(tmp_path, can, said):
    """The daemon waited for ever on 'Name or service not known' (udp_multicast on vcan0), and an empty
    socketcan channel bound the socket to every CAN interface at once."""
    f = tmp_path / "bus.yaml"
    f.write_text(yaml.safe_dump({"can": can}))
    with pytest.raises(ConfigError, match=re.escape(said)):
        config.load(f)


@pytest.mark.parametrize("can", [{"channel": "can0"}, {"channel": "a-fifteen-bytes"}, {"channel": "vcan-h6.1"},
                                 {"interface": "udp_multicast", "channel": "239.74.163.2"},
                                 {"interface": "udp_multicast", "channel": "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"},
                                 {"interface": "virtual", "channel": "any name/at all"},
                                 {"interface": "pcan", "channel": "PCAN_USBBUS1"}])
def test_channels_the_interface_can_open_are_kept(can):
    assert config.from_mapping({"can": can}).can.channel == can["channel"]


@pytest.mark.parametrize("text, said, written", [
    ("sync: {answer_window_s: 5e-2}", "sync.answer_window_s: '5e-2' is not a number (YAML reads 5e-2 as text: "
                                      "write 0.05)", ("0.05",)),
    ("sync: {answer_window_s: 1e-7}", "(YAML reads 1e-7 as text: write 1.0e-07)", ("1.0e-07",)),
    ("sync: {rate_hz: 1E3}", "(YAML reads 1E3 as text: write 1000.0)", ("1000.0",)),
    ("robot: {ticks_per_rev: 8e3}", "robot.ticks_per_rev: '8e3' is not an integer (YAML reads 8e3 as text: "
                                    "write 8000)", ("8000",)),
    ("sync: {rate_hz: '100'}", "sync.rate_hz: '100' is not a number (it is text: write 100.0, without quotes)",
     ("100.0",)),
])
def test_a_number_yaml_reads_as_text_is_refused_saying_how_to_write_it(tmp_path, text, said, written):
    """YAML 1.1 takes an exponent only after a '.' and with a sign: `5e-2` is the string '5e-2', and
    "'5e-2' is not a number" left the reader to guess why. Still refused; the ways it says to write load."""
    f = tmp_path / "text.yaml"
    f.write_text(text + "\n")
    with pytest.raises(ConfigError, match=re.escape(said) + "$"):
        config.load(f)
    for form in written:
        f.write_text(re.sub(r"'?[0-9.]+[eE]?[-+]?[0-9]*'?}", form + "}", text) + "\n")
        assert f.read_text().endswith(f": {form}}}\n") and config.load(f)
    f.write_text("sync: {rate_hz: fast}\n")  # words get no hint
    with pytest.raises(ConfigError, match="sync.rate_hz: 'fast' is not a number$"):
        config.load(f)


def test_reopen_max_s_is_at_least_the_first_retry(tmp_path):
    """The bus waits FIRST_RETRY_S before its first reopen whatever can.reopen_max_s says: 0.01 was
    accepted and was not the longest wait."""
    from ipecd import bus

    f = tmp_path / "retry.yaml"
    f.write_text("can: {reopen_max_s: 0.01}\n")
    with pytest.raises(ConfigError, match=r"can.reopen_max_s: 0.01 is not >= 0.1$"):
        config.load(f)
    f.write_text(f"can: {{reopen_max_s: {bus.FIRST_RETRY_S}}}\n")
    assert config.load(f).can.reopen_max_s == bus.FIRST_RETRY_S


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(tmp_path / "missing.yaml")
    f = tmp_path / "broken.yaml"
    f.write_text("robot: {wheelbase_m: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        config.load(f)


@pytest.mark.parametrize("text, said", [
    ("can:\n  interface: virtual\n  channel: can0\nsync:\n  rate_hz: 1000\ncan:\n  reopen_max_s: 1\n",
     "line 6: duplicate key 'can' (first at line 1)"),
    ("can:\n  channel: can0\n  ids: {sync: 0x80}\n  channel: can1\n",
     "line 4: duplicate key 'channel' (first at line 2)"),
    ("can:\n  ids: {sync: 0x80, robot: 0x181,\n        sync: 0x90}\n",
     "line 3: duplicate key 'sync' (first at line 2)"),
])
def test_a_key_given_twice_is_refused_at_any_depth(tmp_path, text, said):
    """YAML keeps the last of two equal keys: a second `can:` block silently replaced the first one
    whole (its interface and channel back to the defaults), and check-config passed it."""
    f = tmp_path / "twice.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        config.load(f)
    assert str(err.value) == f"{f}: {said}"
    res = _ipecd("check-config", str(f))
    assert res.returncode == 2 and said in res.stderr, res.stderr


@pytest.mark.skipif(not yaml.__with_libyaml__, reason="PyYAML without libyaml: the pure-Python loader alone")
def test_libyaml_reads_every_shipped_yaml_as_the_pure_python_loader_does_and_refuses_a_key_twice():
    """Files are parsed by libyaml (a tenth of the time: a SIGHUP's reload parses on the loop thread),
    refused ones again by the pure-Python loader for its message: the two must agree on what they read."""
    shipped = [resources.default_config_path(), *sorted(resources.scenarios_dir().glob("*.yaml"))]
    assert len(shipped) > 5 and config._FastStrictLoader is not config._StrictLoader
    for path in shipped:
        text = path.read_text(encoding="utf-8")
        assert yaml.load(text, Loader=config._FastStrictLoader) == yaml.load(text, Loader=config._StrictLoader), path
    with pytest.raises(config._DuplicateKey):
        yaml.load("can: {channel: a}\ncan: {channel: b}\n", Loader=config._FastStrictLoader)


def test_merge_keys_may_still_override_what_they_merge(tmp_path):
    f = tmp_path / "merge.yaml"
    f.write_text("robot: &wheels {wheelbase_m: 0.5, wheel_radius_m: 0.1}\n"
                 "trailer:\n  <<: *wheels\n  wheelbase_m: 0.6\n")
    cfg = config.load(f)
    assert (cfg.trailer.wheelbase_m, cfg.trailer.wheel_radius_m, cfg.robot.wheelbase_m) == (0.6, 0.1, 0.5)


def test_a_file_that_is_not_utf8_is_a_config_error_naming_the_byte(tmp_path):
    """A degree sign saved in Latin-1 was a UnicodeDecodeError: a traceback from check-config and the
    start, and on SIGHUP an "internal error" (logged only at the 1st, 2nd, 4th, ...) instead of "not reloaded"."""
    f = tmp_path / "latin1.yaml"
    f.write_bytes("name: robot1\n# the hitch turns 90\u00b0 each way\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1.yaml: not UTF-8 text: byte 33 \(b'\\xb0'\) invalid start byte"):
        config.load(f)


def test_a_file_nested_too_deeply_is_a_config_error_naming_the_file(tmp_path):
    """'[' x 2000 made the YAML parser raise RecursionError: a traceback from check-config and the start,
    and on SIGHUP an "internal error in the main loop" instead of "not reloaded"."""
    f = tmp_path / "deep.yaml"
    f.write_text("zenoh: {connect: " + "[" * 2000 + "]" * 2000 + "}\n")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(f))}: not read: nested too deeply"):
        config.load(f)
    res = _ipecd("check-config", str(f))
    assert res.returncode == 2 and "nested too deeply" in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_an_empty_state_file_is_refused_saying_to_write_null(tmp_path):
    """`state_file: ''` was silently taken as null (the default path, or no saving at all)."""
    f = tmp_path / "empty.yaml"
    f.write_text("state_file: ''\n")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(f))}: state_file: '' names no file: write null"):
        config.load(f)
    f.write_text("state_file: null\n")
    assert config.load(f).state_file is None


def test_overrides_apply_on_top_of_the_file(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("can: {channel: can1}\n")
    cfg = config.load(f, {"can.channel": "vcan7", "estimator.method": "ipec-1994", "name": None})
    assert cfg.can.channel == "vcan7" and cfg.estimator.method == "ipec-1994" and cfg.name == "robot1"
    with pytest.raises(ConfigError, match="estimator.method"):
        config.load(None, {"estimator.method": "nope"})


def test_a_refused_flag_is_blamed_on_the_flag_not_on_the_file(tmp_path):
    """`ipecd --name 'robot 1' check-config F` said "F: name: 'robot 1' does not match": the file was fine."""
    res = _ipecd("--name", "robot 1", "check-config", str(SHIPPED))
    assert res.returncode == 2
    assert res.stderr.strip() == r"ipecd: name (from --name): 'robot 1' does not match [A-Za-z0-9_\-]+"
    res = _ipecd("--iface", "", "check-config", str(SHIPPED))
    assert res.returncode == 2 and res.stderr.startswith("ipecd: can.channel (from --iface): '' is empty"), res.stderr
    # the file's value refused because of a flag: both are named
    res = _ipecd("--interface", "udp_multicast", "check-config", str(SHIPPED))
    assert res.returncode == 2 and res.stderr.startswith(
        f"ipecd: {SHIPPED} (with --interface 'udp_multicast'): can.channel: 'vcan0' (the default) is not an IP "
        f"multicast"), res.stderr
    # and the way to give the channel: `ipecd --interface udp_multicast` alone did not mention --iface
    res = _ipecd("--interface", "udp_multicast")
    assert (res.returncode, res.stderr) == (2, "ipecd: with --interface 'udp_multicast': can.channel: 'vcan0' (the "
                                               "default) is not an IP multicast address, which can.interface "
                                               "'udp_multicast' needs (224.0.0.0/4 or ff00::/8): give one with "
                                               "--iface ADDRESS (e.g. --iface 239.74.163.2) or the key can.channel\n")
    res = _ipecd("--iface", "a/b", "check-config", str(SHIPPED))
    assert res.returncode == 2 and res.stderr.endswith(": give one with --iface CH (e.g. --iface can0) or the key "
                                                       "can.channel\n"), res.stderr
    f = tmp_path / "c.yaml"
    f.write_text("robot: {wheelbase_m: -1}\n")  # the file's own mistake stays the file's
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(f))}: robot.wheelbase_m: -1.0 is not > 0$"):
        config.load(f, {"name": "robot9", "can.channel": "can1"}, flags={"name": "--name"})
    with pytest.raises(ConfigError, match=r"^zenoh.connect\[0\] \(from the command line\): 5 is not a string$"):
        config.load(None, {"zenoh.connect": [5]})


def test_configs_are_frozen():
    cfg = config.Config()
    with pytest.raises(AttributeError):
        cfg.name = "x"  # type: ignore[misc]


def test_every_key_is_documented():
    rows = config.describe()
    paths = [r[0] for r in rows]
    assert "robot.wheelbase_m" in paths and "can.ids.joint" in paths and "zenoh.multicast_scouting" in paths
    assert all(doc for *_, doc in rows)
    limits = {r[0]: r[3] for r in rows}
    assert limits["robot.wheelbase_m"] == "> 0, <= 10" and limits["joint.direction"] == "one of 1, -1"


def test_readme_documents_every_key():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for path, *_ in config.describe():
        assert f"| `{path}` |" in readme, path


def _ipecd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ipecd", *args], capture_output=True, text=True, timeout=60)


def test_check_config_cli(tmp_path):
    ok = _ipecd("check-config", str(SHIPPED))
    assert ok.returncode == 0, ok.stderr
    assert yaml.safe_load(ok.stdout) == config.to_mapping(config.Config())
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: {wheelbase_m: -0.3}\n")
    res = _ipecd("check-config", str(bad))
    assert res.returncode == 2
    assert "robot.wheelbase_m: -0.3 is not > 0" in res.stderr
    bad.write_text("trailer: {wheel_radius: 0.07}\n")
    res = _ipecd("check-config", str(bad))
    assert res.returncode == 2 and "trailer.wheel_radius: unknown key" in res.stderr


def test_check_config_writes_the_can_ids_in_hexadecimal_as_the_file_and_the_dbc_do(tmp_path):
    """0x1A1, not 417: what a CAN engineer compares with candump and the DBC; YAML reads it back the same."""
    f = tmp_path / "ids.yaml"
    f.write_text("can: {ids: {robot: 0x1A1}}\n")
    ok = _ipecd("check-config", str(f), "--keys")
    assert ok.returncode == 0, ok.stderr
    assert "  ids:\n    sync: 0x080\n    robot: 0x1A1\n    trailer: 0x182\n    joint: 0x183\n" in ok.stdout
    assert yaml.safe_load(ok.stdout)["can"]["ids"] == {"sync": 0x80, "robot": 0x1A1, "trailer": 0x182, "joint": 0x183}
    assert "# can.ids.robot [-] default 0x181; >= 0x000, <= 0x7FF: ROBOT_WHEELS frame identifier\n" in ok.stdout


def test_check_config_applies_the_top_level_flags_as_the_daemon_would(tmp_path):
    ok = _ipecd("--iface", "can7", "--name", "robot9", "--estimator", "ipec-1994", "check-config", str(SHIPPED))
    assert ok.returncode == 0, ok.stderr
    shown = yaml.safe_load(ok.stdout)
    assert (shown["can"]["channel"], shown["name"], shown["estimator"]["method"]) == ("can7", "robot9", "ipec-1994")
    kernel = tmp_path / "kernel.yaml"
    kernel.write_text("sync: {timer: kernel}\n")  # socketcan only: fine as written, refused with the flag
    assert _ipecd("check-config", str(kernel)).returncode == 0
    res = _ipecd("--interface", "udp_multicast", "--iface", "239.74.163.2", "check-config", str(kernel))
    assert res.returncode == 2 and "socketcan" in res.stderr, res.stderr


def test_check_config_says_the_publish_rate_the_rounding_comes_to(tmp_path):
    """publish.rate_hz is rounded to a whole divisor of sync.rate_hz (one sample in N): 60 at 100 Hz
    published 50 Hz and nothing said so."""
    from ipecd.daemon import Daemon

    f = tmp_path / "publish.yaml"
    f.write_text("publish: {rate_hz: 60}\n")
    res = _ipecd("check-config", str(f))
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-1] == "# publish.rate_hz 60: one sample in 2 published, 50 Hz at sync.rate_hz 100"
    assert yaml.safe_load(res.stdout)["publish"]["rate_hz"] == 60.0  # still the effective configuration, as YAML
    assert Daemon(config.load(f))._decimate_every == 2  # what the daemon does
    f.write_text("sync: {rate_hz: 1000}\npublish: {rate_hz: 3000}\n")  # never above the sampling rate
    assert "one sample in 1 published, 1000 Hz" in _ipecd("check-config", str(f)).stdout
    assert "# publish" not in _ipecd("check-config", str(SHIPPED)).stdout  # null: every sample, nothing to say


def test_a_zenoh_configuration_zenoh_refuses_stops_the_start_and_check_config(tmp_path):
    """A missing zenoh.config_file or an endpoint Zenoh cannot parse never gets better by retrying:
    exit 2 naming the key, from the daemon and from check-config (the daemon retried for ever)."""
    for zenoh, said in (({"config_file": str(tmp_path / "missing.json5")}, "zenoh.config_file: "),
                        ({"connect": ["nonsense"]}, "zenoh.connect: ['nonsense'] is not accepted by Zenoh")):
        cfg_path = tmp_path / "robot.yaml"
        cfg_path.write_text(yaml.safe_dump({"zenoh": zenoh}))
        for args in (("--config", str(cfg_path)), ("check-config", str(cfg_path))):
            res = _ipecd(*args)
            assert res.returncode == 2 and said in res.stderr, (args, res.stderr)


@pytest.mark.parametrize("sync, least", [({"rate_hz": 1}, "5"), ({"rate_hz": 5, "stale_after_s": 0.9}, "1"),
                                         ({"rate_hz": 100, "answer_window_s": 2}, "1.02"),
                                         ({"rate_hz": 1000, "answer_window_s": 0.5, "stale_after_s": 0.1}, "0.102")])
def test_a_stale_after_s_a_healthy_node_would_trip_is_refused(tmp_path, sync, least):
    """rate_hz 1 with the default 0.5 s flipped every node stale and back each SYNC period, with
    nothing wrong; the bound is 2 periods plus the sampler's answer window, in periods (3..100)."""
    f = tmp_path / "slow.yaml"
    f.write_text(yaml.safe_dump({"sync": sync}))
    # without daemon=True (the emulator's, replay's: they keep no stale timer) it is accepted
    assert config.load(f).sync.stale_after_s == sync.get("stale_after_s", 0.5)
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(f))}: sync.stale_after_s: .* is shorter than "
                                          rf"{re.escape(least)} s at sync.rate_hz"):
        config.load(f, daemon=True)
    res = _ipecd("check-config", str(f))
    assert res.returncode == 2 and f"make it at least {least}" in res.stderr, res.stderr
    f.write_text(yaml.safe_dump({"sync": {**sync, "stale_after_s": float(least)}}))
    assert config.load(f, daemon=True).sync.stale_after_s == float(least)  # the bound itself is fine


def test_a_rate_too_low_for_any_stale_after_s_says_so_and_the_lowest_rate_that_works(tmp_path):
    """At 0.05 Hz the least stale_after_s is 100 s, above the key's bound of 60: the error said "make it
    at least 100", which the key refuses. It now names the rate as what must change."""
    f = tmp_path / "slowest.yaml"
    f.write_text(yaml.safe_dump({"sync": {"rate_hz": 0.05, "stale_after_s": 60}}))
    with pytest.raises(ConfigError) as err:
        config.load(f, daemon=True)
    assert str(err.value) == (f"{f}: sync.rate_hz: 0.05 is too low for any allowed sync.stale_after_s: a healthy "
                              "node goes up to 100 s between two used answers at this rate (2 SYNC periods plus "
                              "the answer window's 3), and sync.stale_after_s is at most 60 s; make sync.rate_hz "
                              "at least 0.0834")
    f.write_text(yaml.safe_dump({"sync": {"rate_hz": 0.0834, "stale_after_s": 60}}))
    assert config.load(f, daemon=True).sync.rate_hz == 0.0834  # the rate it names works


def test_the_stale_bound_follows_the_sampler_window_and_keeps_the_defaults():
    from ipecd.sampler import Sampler

    for rate, window in ((1, 0.05), (10, 0.05), (100, 0.05), (100, 2.0), (20, 1.0), (5000, 0.05)):
        sync = config.Sync(rate_hz=rate, answer_window_s=window)
        syncs = Sampler.for_rate(rate, window).window_syncs
        assert config.least_stale_after_s(sync) == pytest.approx((2 + syncs) / rate)
    assert config.least_stale_after_s(config.Sync()) == pytest.approx(0.07)  # 100 Hz, 50 ms: 0.5 s is ample


def test_at_the_bound_a_healthy_node_never_goes_stale_and_below_it_does():
    """The bound is the daemon's own rules played out: the real sampler and StaleWatch at 1 Hz, a node
    whose answer to SYNC 1 is lost and whose answer to SYNC 2 comes just before the window gives it up."""
    from types import SimpleNamespace

    from ipecd.health import StaleWatch
    from ipecd.sampler import Sampler

    least = config.least_stale_after_s(config.Sync(rate_hz=1.0))
    for stale_after_s, goes_stale in ((least, False), (0.95 * least, True)):
        sampler, watch, seen_stale = Sampler.for_rate(1.0, 0.05), StaleWatch(["robot"]), False
        answers = {0: 0.001, 2: 2 + sampler.window_syncs - 0.001, 5: 5.001, 6: 6.001, 7: 7.001}
        for step in range(800):  # the daemon's housekeeping: every 10 ms
            now = step / 100
            for counter, at in answers.items():  # what came since the last step, before this step's SYNC
                if now - 0.01 < at <= now:
                    sampler.on_node(SimpleNamespace(node="robot", counter=counter, reading=None), at)
            if step % 100 == 0:
                sampler.on_sync(step // 100, now)
            seen_stale |= bool(watch.update(sampler.stats.used_by_node, True, now, stale_after_s))
        assert sampler.stats.used_by_node["robot"] == 5  # the late one was used, not `late`
        assert seen_stale is goes_stale, stale_after_s


def test_relative_paths_in_a_file_are_relative_to_that_file(tmp_path, monkeypatch):
    """Under systemd the working directory is `/`: `config_file: zenoh.json5` beside the file passed
    check-config run from that directory and stopped the service."""
    etc = tmp_path / "etc"
    etc.mkdir()
    (etc / "zenoh.json5").write_text('{mode: "peer"}\n')
    f = etc / "ipecd.yaml"
    f.write_text("zenoh: {config_file: zenoh.json5}\nstate_file: state/pose.json\n")
    for cwd in ("/", str(etc), str(tmp_path)):
        monkeypatch.chdir(cwd)
        cfg = config.load(Path(f).relative_to(tmp_path) if cwd == str(tmp_path) else f, daemon=True)
        assert (cfg.zenoh.config_file, cfg.state_file) == (str(etc / "zenoh.json5"), str(etc / "state" / "pose.json"))
    f.write_text(f"zenoh: {{config_file: {etc / 'zenoh.json5'}}}\nstate_file: null\n")  # absolute, null: as given
    cfg = config.load(f)
    assert (cfg.zenoh.config_file, cfg.state_file) == (str(etc / "zenoh.json5"), None)


@pytest.mark.parametrize(("data", "said"), [([1, 2], "the configuration: [1, 2] is not a mapping of keys"),
                                           ("text", "the configuration: 'text' is not a mapping of keys"),
                                           ({"can": 5}, "can: 5 is not a mapping of keys")])
def test_a_file_that_is_not_a_mapping_is_refused_with_or_without_a_flag(data, said):
    """With --iface the flag was applied first: a list crashed (AttributeError) and `can: 5` was
    replaced by the flag's mapping, silently accepted."""
    for overrides in (None, {"can.channel": "can7"}):
        with pytest.raises(ConfigError) as err:
            config.from_mapping(data, overrides)
        assert str(err.value) == said
    assert config.from_mapping({"can": None}, {"can.channel": "can7"}).can.channel == "can7"  # `can:` left empty


def test_version_and_help():
    from ipecd import __version__

    res = _ipecd("--version")
    assert res.returncode == 0 and res.stdout.strip() == f"ipecd {__version__}"
    res = _ipecd("--help")
    assert res.returncode == 0 and "check-config" in res.stdout and "--iface" in res.stdout


@pytest.mark.parametrize("sub", [["emulate", "--scenario", "paper-square"], ["replay", "run.log"], ["demo"],
                                 ["check-config", "x.yaml"], []])
def test_options_given_before_the_subcommand_are_kept(tmp_path, sub):
    """`ipecd --config F --iface can7 emulate ...` runs on F and can7: the subcommand's own options of
    the same names must not reset them to their defaults (they did: emulate ran on vcan0)."""
    from ipecd.cli import build_parser, common

    cfg_file = tmp_path / "robot.yaml"
    cfg_file.write_text("name: from_file\ncan: {channel: can3}\n")
    args = build_parser().parse_args(["--config", str(cfg_file), "--iface", "can7", "--interface", "virtual",
                                      "--estimator", "dead-reckoning", *sub])
    cfg = common.load_config(args)
    assert (cfg.name, cfg.can.channel, cfg.can.interface, cfg.estimator.method) == \
        ("from_file", "can7", "virtual", "dead-reckoning")
    args = build_parser().parse_args(["--name", "r2", *sub])
    assert common.load_config(args).name == "r2"
    if sub[:1] in (["emulate"], ["replay"], ["demo"]):  # given after it, its own options count as well
        args = build_parser().parse_args([*sub, "--config", str(cfg_file)])
        assert common.load_config(args).can.channel == "can3"
    args = build_parser().parse_args(sub)
    assert common.load_config(args) == config.load(None)  # nothing given: the defaults
    assert args.log_level == "info"
    # --log-level before the subcommand, and after it (it was refused there: "unrecognized arguments")
    assert build_parser().parse_args(["--log-level", "error", *sub]).log_level == "error"
    if sub:
        assert build_parser().parse_args([*sub, "--log-level", "warning"]).log_level == "warning"


def test_the_demo_at_a_slow_scenario_rate_lengthens_a_stale_after_s_meant_for_another(tmp_path):
    """The demo's daemon samples at the scenario's rate, not the file's: a file's 0.5 s, fine at its
    100 Hz, would stop the demo of a 4 Hz scenario; it is lengthened to what 4 Hz needs, never shortened."""
    from ipecd.cli.demo import _demo_config
    from ipecd.daemon import Daemon

    scenario = tmp_path / "slow.yaml"
    scenario.write_text("rate_hz: 4\npath: [{straight: 0.2}]\n")
    demo, _ = _demo_config(argparse.Namespace(scenario=str(scenario)))
    assert (demo.sync.rate_hz, demo.sync.stale_after_s) == (4.0, 1.25)
    Daemon(demo)  # the daemon's checks pass
    f = tmp_path / "robot.yaml"
    f.write_text("sync: {stale_after_s: 3.0}\n")
    demo, _ = _demo_config(argparse.Namespace(config=str(f), scenario=str(scenario)))
    assert demo.sync.stale_after_s == 3.0


def test_the_kernel_timer_is_the_daemons_business_only(tmp_path):
    """A robot's file with `sync.timer: kernel` still serves the emulator, the demo and replay on any
    interface; the daemon, `check-config` and a Daemon built in-process refuse it off socketcan."""
    from ipecd.cli.demo import _demo_config
    from ipecd.daemon import Daemon

    f = tmp_path / "robot.yaml"
    f.write_text("sync: {timer: kernel}\n")
    emulate = {"can.interface": "udp_multicast", "can.channel": "239.74.163.2"}  # emulate --interface --iface
    assert config.load(f, emulate).sync.timer == "kernel"
    assert config.load(f, daemon=True).can.interface == "socketcan"
    with pytest.raises(ConfigError, match="needs can.interface 'socketcan'"):
        config.load(f, {"can.interface": "virtual"}, daemon=True)
    with pytest.raises(ConfigError, match="needs can.interface 'socketcan'"):
        Daemon(config.load(f, {"can.interface": "virtual"}))
    demo, _ = _demo_config(argparse.Namespace(config=str(f), scenario="paper-square"))
    assert (demo.can.interface, demo.sync.produce, demo.sync.timer) == ("virtual", False, "daemon")
    res = _ipecd("check-config", str(f))
    assert res.returncode == 0, res.stderr
    f.write_text("can: {interface: udp_multicast, channel: 239.74.163.2}\nsync: {timer: kernel}\n")
    res = _ipecd("check-config", str(f))
    assert res.returncode == 2 and "sync.timer: 'kernel' needs can.interface 'socketcan'" in res.stderr


@pytest.mark.parametrize(("text", "said"), [
    ("state_file: ~/ipecd/pose.json", "state_file: '~/ipecd/pose.json': paths are not expanded (~ is taken as "
     "written): write the absolute path (here: {home}/ipecd/pose.json), or one relative to the configuration "
     "file's directory"),
    ("state_file: $STATE_DIRECTORY/pose.json", "state_file: '$STATE_DIRECTORY/pose.json': paths are not expanded "
     "($VARIABLE is taken as written): write null, which under systemd is $STATE_DIRECTORY/pose.json, or the "
     "absolute path"),
    ("zenoh: {config_file: '${IPECD_NOT_SET}/zenoh.json5'}", "zenoh.config_file: '${IPECD_NOT_SET}/zenoh.json5': "
     "paths are not expanded ($VARIABLE is taken as written): write the absolute path, or one relative to the "
     "configuration file's directory"),
])
def test_a_path_with_a_tilde_or_a_variable_is_refused_saying_paths_are_not_expanded(tmp_path, text, said):
    """`state_file: ~/ipecd/pose.json` passed check-config as <the file's directory>/~/ipecd/pose.json,
    and `$STATE_DIRECTORY/pose.json` as a directory named `$STATE_DIRECTORY`: no shell reads the file."""
    f = tmp_path / "paths.yaml"
    f.write_text(text + "\n")
    res = _ipecd("check-config", str(f))
    assert res.returncode == 2
    assert res.stderr == f"ipecd: {f}: {said.replace('{home}', str(Path.home()))}\n"
    with pytest.raises(ConfigError, match="paths are not expanded"):  # built from a mapping too
        config.from_mapping({"state_file": "~/pose.json"})
    keeps = tmp_path / "keeps.yaml"
    keeps.write_text("state_file: state~1/pose.json\n")  # a ~ that does not start the path is a name as any
    assert config.load(keeps).state_file == str(tmp_path / "state~1" / "pose.json")


def test_check_config_and_the_daemon_warn_of_a_state_file_whose_directory_does_not_exist(tmp_path):
    """It passed in silence, and the daemon said only 'no saved pose ... yet' (resume) or made the
    directory at its first save: a typo in the path went unseen. A warning now, the exit status still 0
    (the daemon runs with it: it makes the directory where it may)."""
    from zenoh_helpers import free_endpoint

    f = tmp_path / "state.yaml"
    f.write_text("state_file: nodir/pose.json\nresume: true\ncan: {interface: virtual, channel: warnstate}\n"
                 f"zenoh: {{multicast_scouting: false, listen: ['{free_endpoint()}']}}\n")  # a port: findable
    warning = (f"ipecd: warning: state_file: {tmp_path}/nodir/pose.json: the directory {tmp_path}/nodir does not "
               f"exist: the daemon tries to make it at its first save, and resume finds no saved pose there; "
               f"check the path, or make the directory\n")
    res = _ipecd("check-config", str(f))
    assert (res.returncode, res.stderr) == (0, warning)
    assert yaml.safe_load(res.stdout)["state_file"] == str(tmp_path / "nodir" / "pose.json")
    daemon = subprocess.Popen([sys.executable, "-m", "ipecd", "--config", str(f)], stderr=subprocess.PIPE, text=True)
    try:
        assert daemon.stderr is not None
        first = daemon.stderr.readline()
    finally:
        daemon.terminate()
        daemon.communicate(timeout=30)
    assert first.endswith(" ipecd WARNING ipecd.cli.daemon: " + warning.removeprefix("ipecd: warning: "))
    (tmp_path / "nodir").mkdir()
    res = _ipecd("check-config", str(f))
    assert (res.returncode, res.stderr) == (0, "")


def test_check_config_keys_lists_every_key_with_its_unit_default_bounds_and_meaning():
    """README: `ipecd check-config FILE --keys` (review AC: nothing ran it)."""
    res = _ipecd("check-config", str(SHIPPED), "--keys")
    assert res.returncode == 0, res.stderr
    listed = [ln for ln in res.stdout.splitlines() if ln.startswith("# ") and " default " in ln]
    assert len(listed) == len(config.describe())
    assert "# robot.wheelbase_m [m] default 0.34; > 0, <= 10: distance between the two wheels' contact points" \
        in listed
    assert "# name [-] default 'robot1'; matches [A-Za-z0-9_\\-]+: robot name; the Zenoh key prefix is " \
        "ipecd/<name>/" in listed


def test_check_config_warns_of_a_zenoh_session_no_other_can_find(tmp_path):
    """Review AB: multicast scouting off and no endpoint passed in silence; the daemon then ran `ok` and
    no subscriber ever heard it. A warning (the exit status still 0), gone once it listens somewhere."""
    f = tmp_path / "alone.yaml"
    f.write_text("zenoh: {multicast_scouting: false}\n")
    res = _ipecd("check-config", str(f))
    assert res.returncode == 0
    assert res.stderr.startswith("ipecd: warning: zenoh: multicast scouting is off and the session has no endpoint")
    assert "give zenoh.listen" in res.stderr
    f.write_text("zenoh: {multicast_scouting: false, listen: ['tcp/127.0.0.1:7447']}\n")
    res = _ipecd("check-config", str(f))
    assert (res.returncode, res.stderr) == (0, "")
