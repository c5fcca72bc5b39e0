"""Faults injected into the SIL twin (mrt_deploy/faults.py): every fault of issue 11 is a
one-line reproducible run, the loop stops the cars, and the log says when the fault acted and
when every car stood still."""

import pytest

from mrt_deploy import protocol
from mrt_deploy.faults import Fault, FaultSpecError, parse_fault
from mrt_deploy.link import LinkError
from mrt_deploy.loop import LoopConfig
from mrt_deploy.runlog import read_log
from mrt_deploy.sil import run_sil, short_scenario

SMALL = {"camera_width_px": 960, "render_px_per_mm": 0.5, "top_view_px_per_mm": 0.5}


@pytest.mark.parametrize("text, fault", [
    ("usb-unplug@4s", Fault("usb-unplug", 4.0)),
    ("camera-freeze@3", Fault("camera-freeze", 3.0)),
    ("link-drop@5.5s", Fault("link-drop", 5.5)),
    ("robot-hidden:1@2s", Fault("robot-hidden", 2.0, 1)),
    ("policy-nan@0s", Fault("policy-nan", 0.0)),
])
def test_parse_fault(text, fault):
    assert parse_fault(text) == fault
    assert parse_fault(str(fault)) == fault


@pytest.mark.parametrize("text, word", [
    ("usb-unplug", "KIND@SECONDS"),
    ("usb-pull@4s", "unknown fault 'usb-pull'"),
    ("camera-freeze@-1s", "finite number of seconds >= 0"),
    ("camera-freeze@nans", "finite number"),
    ("camera-freeze@infs", "finite number"),
    ("robot-hidden@2s", "needs the robot id"),
    ("robot-hidden:x@2s", "needs the robot id"),
    ("robot-hidden:7@2s", "there is no robot 7"),
    ("policy-nan:1@2s", "only robot-hidden takes a robot id"),
])
def test_bad_fault_specs_are_refused_with_a_named_error(text, word):
    with pytest.raises(FaultSpecError, match="--fault") as err:
        parse_fault(text, robot_ids=(0, 1, 2))
    assert word in str(err.value) and "\n" not in str(err.value)


# kind -> (stop kind, longest time from the fault to every car standing still [s])
EXPECTED = {
    "policy-nan": ("bad_command", 0.15),
    "camera-freeze": ("camera_frozen", 0.35),
    "robot-hidden": ("robot_lost", 0.75),
    "link-drop": ("link_lost", 0.45),  # the cars' 300 ms watchdog, the bridge tells the host
    "usb-unplug": ("exception", 0.45),  # the watchdog again; the loop ends with LinkError
}


@pytest.mark.parametrize("spec", ["policy-nan@1s", "camera-freeze@1s", "robot-hidden:1@1s",
                                  "link-drop@1s", "usb-unplug@1s"])
def test_every_fault_stops_the_cars_and_is_logged(spec, tmp_path):
    fault = parse_fault(spec)
    run = run_sil(short_scenario(), out_dir=tmp_path, disturbance=False,
                  loop=LoopConfig(video=False), faults=[fault], **SMALL)
    kind, bound = EXPECTED[fault.kind]
    log = read_log(tmp_path / "run.jsonl")
    assert log.end is not None and log.end["reason_kind"] == kind, log.end
    if fault.kind == "usb-unplug":
        assert isinstance(run.error, LinkError) and run.bridge.port in str(run.error)
        assert "stop frames" in str(run.error) and "LinkError" in log.end["error"]
    else:
        assert run.error is None and log.end["error"] is None
    faults = [r for r in _records(tmp_path) if r["type"] == "fault"]
    assert len(faults) == 1 and faults[0]["fault"] == spec and faults[0]["t_s"] == pytest.approx(1.0)
    assert log.end["faults"][0]["t_s"] == pytest.approx(1.0)
    still = log.end["stood_still_s"]
    assert still == pytest.approx(run.stood_still_s) and fault.at_s <= still <= fault.at_s + bound, still
    assert all(w == (0.0, 0.0) for w in run.bridge.wheels.values())
    # no car moved after the time the log gives
    for t, pose in run.camera.history:
        if t > still + 1e-9:
            assert float((pose - run.camera.history[-1][1]).abs().max()) < 0.05
    if fault.kind in ("policy-nan", "camera-freeze", "robot-hidden"):
        tail = run.bridge.frames[-4:]  # the stop frames reached the radio
        assert [f.robot_id for f in tail] == [protocol.BROADCAST_ID, 0, 1, 2]
        assert all(f.is_stop() for f in tail)
        assert log.end["stop_confirmation"]["by"] == "acknowledged"
    if fault.kind == "link-drop":
        assert log.end["stop_confirmation"]["by"] == "watchdog"
    if fault.kind == "robot-hidden":
        # the car is gone from the frames: the loop's vision looked for it in every frame from
        # the fault to the stop (the coarse whole-view search, never the full-scale full frame)
        # and robot_lost still stopped the cars after lost_robot_timeout_s
        hidden = [s for s in log.steps if s["t_s"] >= fault.at_s - 1e-9]
        assert hidden and all(s["held"][1] for s in hidden)
        assert log.end["vision_full_frames"] == 0
        # (+ 1: the frame in which robot_lost fired has no step record)
        assert log.end["vision_fallback_frames"] == len(hidden) + 1
        assert "robot 1 not detected" in log.end["reason"]


def test_faults_before_they_act_change_nothing(tmp_path):
    """A fault set after the run's end never acts (its record says so)."""
    run = run_sil(short_scenario(), out_dir=tmp_path, disturbance=False,
                  loop=LoopConfig(video=False, max_steps=5),
                  faults=[Fault("camera-freeze", 99.0)], **SMALL)
    assert run.result.reason.kind == "max_steps" and run.faults[0]["t_s"] is None
    assert not [r for r in _records(tmp_path) if r["type"] == "fault"]


def _records(folder):
    import json

    return [json.loads(x) for x in (folder / "run.jsonl").read_text().splitlines()]


def test_link_faults_benchmark_figures_on_small_sizes():
    """benchmarks/link_faults.py's figures, cut down: what it prints and records holds."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "link_faults.py"
    spec = importlib.util.spec_from_file_location("link_faults", path)
    lf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lf)
    assert lf.computed_rate() == pytest.approx(2.0 ** -47)
    g = lf.measured_garbage(200_000)
    assert g["accepted"] == 0 and g["upper_95_per_byte"] == pytest.approx(3 / 200_000)
    t = lf.truncation(2000)
    assert t["lost"] == 0 and t["spurious"] == 0 and t["in_order"] and t["truncated"] > 800
    c = lf.measured_crc_stage(2000)
    assert c["passed"] <= 2
    tp = lf.throughput(size=1 << 16, runs=1)
    assert set(tp) >= {"random", "valid frames", "all start bytes (0xFD)"}
    record = {"machine": "m", "commit": "c", "load_before": 1.0, "load_after": 1.0,
              "computed_per_byte": lf.computed_rate(), "garbage": g, "crc_stage": c,
              "truncation": t, "throughput": tp,
              "faults": [{"fault": "policy-nan@1s", "stop": "bad_command", "error": None,
                          "stop_sent_s": 1.0, "confirmed": "acknowledged at 1.10 s",
                          "stood_still_s": 1.1, "still_after_fault_s": 0.1,
                          "command": "mrt-deploy sim --fault policy-nan@1s"}]}
    text = "\n".join(lf.section_lines(record))
    assert "| policy-nan@1s | bad_command |" in text and "0 valid frames lost" in text
