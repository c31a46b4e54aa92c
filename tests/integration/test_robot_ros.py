"""The robot side over ROS 2 topics the way rmw_zenoh carries them (``--wire ros2``), with real
zenoh sessions through a ``fusion router`` on loopback TCP (multicast scouting off).

The robot lidar's sensor node (in a thread) publishes LaserScan with the rmw_zenoh key,
attachment and tokens; a raw-zenoh "ROS peer" in the test publishes corner 1 as a foreign lidar
(256 beams) and, on corner 2's topic, a sample without an attachment and one whose CDR is cut
short. The policy node (in a thread) acts on the first two, counts the others by reason and
never uses them, says every tick's velocity on /cmd_vel and its action on /robot/action, and a
zero Twist when it stops.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rosbags.rosbag2  # noqa: F401  (the recorder and the replay, in child processes)
from conftest import wait_for
from mcap import reader as mcap_reader
from mcap_ros2 import decoder as mcap_ros2_decoder

from fusionrl.core.config import load_settings
from fusionrl.core.keys import Keys
from fusionrl.core.session import open_session
from fusionrl.robot.config import build_config
from fusionrl.robot.ros.cdr import TwistMsg, decode_twist, decode_uint8, encode_laserscan
from fusionrl.robot.ros.names import (
    LASER_SCAN,
    TWIST,
    UINT8,
    Attachment,
    decode_attachment,
    encode_attachment,
    topic_key,
)
from fusionrl.robot.ros.scans import to_laserscan
from fusionrl.robot.ros.topics import ACTION_TWISTS
from fusionrl.robot.scan import Scan, decode_action, encode_scan

pytestmark = pytest.mark.integration

DOMAIN = 7


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from fusionrl.models import make_q_network
    from fusionrl.models.weights import save

    path = tmp_path_factory.mktemp("robot-ros") / "acc-dp.safetensors"
    return save(
        path, make_q_network("acc-dp", seed=3), architecture="acc-dp", version=1, learner_step=0
    )


def _foreign_scan(now: float) -> bytes:
    """Corner 1 as another lidar would send it: 256 beams over the same 180 degrees."""
    ours = to_laserscan(
        np.full(128, 1.2, np.float32), capture_time_s=now, frame_id="c1", scan_time_s=0.1
    )
    inc = math.pi / 256
    msg = dataclasses.replace(
        ours,
        ranges=np.full(256, 1.2, np.float32),
        angle_min=-math.pi / 2 + inc / 2,
        angle_increment=inc,
        angle_max=math.pi / 2 - inc / 2,
    )
    return encode_laserscan(msg)


def _attachment(sample: Any) -> Attachment:
    att = sample.attachment
    return decode_attachment(None if att is None else att.to_bytes())


def test_sensor_and_policy_nodes_over_rmw_zenoh_topics(router_endpoint: str, weights: Path) -> None:
    from fusionrl.robot.policy_node import run_policy_node
    from fusionrl.robot.sensor_node import run_sensor_node

    run = f"ros-{uuid.uuid4().hex[:6]}"
    settings = load_settings(None, {"zenoh": {"run": run, "connect": (router_endpoint,)}})
    config = build_config({"wire": "ros2", "ros_domain_id": DOMAIN})
    keys = Keys(run)
    stop = threading.Event()
    out: dict[str, Any] = {}

    def start(name: str, target: Any, **kw: Any) -> threading.Thread:
        def body() -> None:
            out[name] = target(settings.zenoh, config, stop=stop, **kw)

        t = threading.Thread(target=body, name=name, daemon=True)
        t.start()
        return t

    threads = [
        start("sensor", run_sensor_node, sensor="robot"),
        start("policy", run_policy_node, weights=str(weights)),
    ]
    twists: list[tuple[TwistMsg, Attachment]] = []
    ros_actions: list[int] = []
    actions: list[Any] = []
    with open_session(settings.zenoh) as session:
        handles: list[Any] = [
            session.declare_subscriber(
                topic_key(DOMAIN, "/cmd_vel", TWIST),
                lambda s: twists.append((decode_twist(s.payload.to_bytes()), _attachment(s))),
            ),
            session.declare_subscriber(
                topic_key(DOMAIN, "/robot/action", UINT8),
                lambda s: ros_actions.append(decode_uint8(s.payload.to_bytes())),
            ),
            session.declare_subscriber(
                keys.robot_action, lambda s: actions.append(decode_action(s.payload.to_bytes()))
            ),
        ]
        frames: Any = session.declare_publisher(keys.robot_frame("robot"))
        corner1: Any = session.declare_publisher(topic_key(DOMAIN, "/corner1/scan", LASER_SCAN))
        corner2 = session.declare_publisher(topic_key(DOMAIN, "/corner2/scan", LASER_SCAN))
        handles += [frames, corner1, corner2]
        gid = (77).to_bytes(8, "little") + bytes(8)
        try:
            wait_for(lambda: frames.matching_status.matching, 20.0, "the sensor node's frames")
            wait_for(lambda: corner1.matching_status.matching, 20.0, "the policy's LaserScans")
            seq = 0

            def tick() -> bool:
                nonlocal seq
                seq += 1
                now = time.time()
                frames.put(encode_scan(Scan(0, seq, 5, now, np.full(128, 2.0, np.float32))))
                att = encode_attachment(Attachment(seq, time.time_ns(), gid))
                corner1.put(_foreign_scan(now), attachment=att)
                corner2.put(_foreign_scan(now))  # no attachment: rmw_zenoh requires one
                corner2.put(_foreign_scan(now)[:-4], attachment=att)  # cut short
                time.sleep(0.1)
                return sum(bool(a.present[0] and a.present[1]) for a in actions) >= 5

            wait_for(tick, 30.0, "five decisions with the robot lidar and corner 1 present")
            tokens = [
                str(r.ok.key_expr)
                for r in session.liveliness().get(f"@ros2_lv/{DOMAIN}/**", timeout=5.0)
                if r.ok is not None
            ]
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=20.0)
            time.sleep(0.3)  # the zero Twist the policy sends on its way out
            for h in handles:
                h.undeclare()
    assert not any(t.is_alive() for t in threads)
    rec = out["policy"]
    # the robot lidar's scans came over the ROS path, corner 1 from a foreign geometry
    assert rec["policy/accepted[robot]"] > 0 and rec["policy/accepted[corner1]"] > 0
    # corner 2 sent nothing usable: each malformed sample counted by reason, none used
    assert rec["policy/accepted[corner2]"] == 0
    assert rec["policy/rejected[corner2.no_attachment]"] > 0
    assert rec["policy/rejected[corner2.truncated]"] > 0
    assert not any(a.present[2] for a in actions)
    # every tick's command: one of the seven velocities, numbered from 1, and the action id
    assert twists and all(tw in ACTION_TWISTS for tw, _ in twists[:-1])
    seqs = [att.sequence_number for _, att in twists]  # consecutive from where we joined
    assert seqs[0] >= 1 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert twists[-1][0] == TwistMsg()  # stopped: zero velocity
    # /robot/action carries the action the plant got on robot/action, tick for tick
    k = min(len(ros_actions), len(actions), len(twists) - 1) - 1
    assert k > 0 and ros_actions[-k:] == [a.action for a in actions][-k:]
    assert [tw for tw, _ in twists[-k - 1 : -1]] == [ACTION_TWISTS[a] for a in ros_actions[-k:]]
    # discovery: both nodes, the scan publisher, the two command publishers, the subscriptions
    assert any(t.endswith("/NN/%/%/robot_lidar") for t in tokens), tokens
    assert any(t.endswith("/NN/%/%/policy") for t in tokens), tokens
    scan_pub = (
        "/MP/%/%/robot_lidar/%robot%scan/sensor_msgs::msg::dds_::LaserScan_/"
        f"{LASER_SCAN.hash}/2::,5:,:,:,,"
    )
    assert any(t.endswith(scan_pub) for t in tokens), tokens
    assert sum("/MS/%/%/policy/" in t for t in tokens) == 3, tokens
    assert any("/MP/%/%/policy/%cmd_vel/geometry_msgs::msg::dds_::Twist_/" in t for t in tokens)


def test_fusion_robot_lockstep_over_ros_runs_episodes_like_fusion_eval(
    tmp_path: Path, weights: Path
) -> None:
    """The whole robot side (router, three sensor nodes, the policy node, the plant: real
    processes) with every scan a LaserScan and every command a Twist: the same episodes as
    ``fusion eval`` on the same starts."""
    import json
    import subprocess

    from conftest import child_env, fusion_argv

    from fusionrl.core.config import ArenaConfig
    from fusionrl.evaluation import evaluate, load_configs

    out = tmp_path / "record.json"
    done = subprocess.run(
        fusion_argv(
            "robot",
            "--weights",
            str(weights),
            "--lockstep",
            "--wire",
            "ros2",
            "--ros-domain-id",
            "9",
            "--episodes",
            "2",
            "--out",
            str(out),
            "--log-dir",
            str(tmp_path / "logs"),
            "--timeout-s",
            "90",
            "--run",
            f"rr-{uuid.uuid4().hex[:6]}",
        ),
        env={**child_env(), "FUSION_ARENA__MAX_EPISODE_STEPS": "40"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    logs = {p.name: p.read_text()[-2000:] for p in (tmp_path / "logs").glob("*.log")}
    assert done.returncode == 0, (done.stderr, logs)
    record = json.loads(out.read_text())
    assert record["episodes"] == 2 and record["robot"]["stalled_episodes"] == 0
    assert record["robot"]["present_share"] == [1.0, 1.0, 1.0]
    ref = evaluate(
        weights, configs=load_configs()[:2], sensors="all", arena=ArenaConfig(max_episode_steps=40)
    )
    np.testing.assert_allclose(record["returns"], ref.returns, rtol=0, atol=1e-9)
    assert record["lengths"] == ref.lengths.tolist()


def test_record_writes_a_rosbag2_the_mcap_reader_reads(
    router_endpoint: str, tmp_path: Path
) -> None:
    from fusionrl.robot.ros.bag import record
    from fusionrl.robot.ros.bus import RosNode
    from fusionrl.robot.ros.cdr import encode_twist
    from fusionrl.robot.ros.names import CMD_VEL_QOS, SENSOR_DATA_QOS

    settings = load_settings(None, {"zenoh": {"connect": (router_endpoint,)}})
    bag = tmp_path / "bag"
    stop = threading.Event()
    counts: dict[str, int] = {}
    t = threading.Thread(
        target=lambda: counts.update(record(settings.zenoh, domain_id=DOMAIN, out=bag, stop=stop)),
        daemon=True,
    )
    t.start()
    with open_session(settings.zenoh) as session:
        node = RosNode(session, name="peer", domain_id=DOMAIN, epoch=1)
        scan = node.publisher("/corner2/scan", LASER_SCAN, SENSOR_DATA_QOS)
        cmd = node.publisher("/cmd_vel", TWIST, CMD_VEL_QOS)
        try:
            wait_for(lambda: scan.matching and cmd.matching, 20.0, "the recorder")
            for k in range(5):
                r = np.full(128, 0.5 + k, np.float32)
                msg = to_laserscan(
                    r, capture_time_s=50.0 + k, frame_id="corner2_laser", scan_time_s=0.1
                )
                scan.put(encode_laserscan(msg))
                cmd.put(encode_twist(ACTION_TWISTS[k]))
            time.sleep(1.0)  # the samples reach the recorder before it stops
        finally:
            stop.set()
            t.join(timeout=20.0)
            scan.close()
            cmd.close()
            node.close()
    assert not t.is_alive()
    assert counts["/corner2/scan"] == 5 and counts["/cmd_vel"] == 5
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        got = [(ch.topic, m) for _, ch, _, m in reader.iter_decoded_messages()]
    scans = [m for topic, m in got if topic == "/corner2/scan"]
    assert [s.header.stamp.sec for s in scans] == [50, 51, 52, 53, 54]
    assert scans[0].header.frame_id == "corner2_laser" and scans[2].ranges[0] == 2.5
    twists = [m for topic, m in got if topic == "/cmd_vel"]
    assert [tw.linear.x for tw in twists] == [a.linear_x for a in ACTION_TWISTS[:5]]


def test_a_recorded_lockstep_run_replays_to_the_same_actions(
    router_endpoint: str, tmp_path: Path, weights: Path
) -> None:
    """``fusion robot record`` beside a lock-step run over the ROS path (real processes, one
    router), then ``fusion robot replay`` of that bag with the same weights: every recorded
    action is reproduced, and the bag holds one action per decided tick."""
    import json
    import signal
    import subprocess

    from conftest import child_env, fusion_argv

    bag = tmp_path / "bag"
    recorder = subprocess.Popen(
        fusion_argv(
            "robot",
            "record",
            "--out-dir",
            str(bag),
            "--connect",
            router_endpoint,
            "--ros-domain-id",
            "11",
            "--json",
        ),
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(3.0)  # the recorder's subscriptions are declared before the run publishes
        assert recorder.poll() is None, recorder.communicate()
        out = tmp_path / "record.json"
        done = subprocess.run(
            fusion_argv(
                "robot",
                "--weights",
                str(weights),
                "--lockstep",
                "--wire",
                "ros2",
                "--episodes",
                "2",
                "--out",
                str(out),
                "--connect",
                router_endpoint,
                "--log-dir",
                str(tmp_path / "logs"),
                "--timeout-s",
                "90",
                "--run",
                f"rb-{uuid.uuid4().hex[:6]}",
            ),
            # the domain from the environment, as ROS 2 users give it: the recorder hears
            # nothing unless every part of the run honours it
            env={**child_env(), "FUSION_ARENA__MAX_EPISODE_STEPS": "30", "ROS_DOMAIN_ID": "11"},
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        time.sleep(1.0)  # the last samples reach the recorder
    finally:
        recorder.send_signal(signal.SIGINT)
        rec_out, rec_err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, rec_err[-2000:]
    counts = json.loads(rec_out.strip().splitlines()[-1])["messages"]
    record = json.loads(out.read_text())
    ticks = sum(record["lengths"])
    assert counts["/robot/action"] >= ticks and counts["/robot/scan"] >= ticks
    replayed, human = (
        subprocess.run(
            fusion_argv("robot", "replay", str(bag), "--weights", str(weights), *json_flag),
            env=child_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )
        for json_flag in (["--json"], [])
    )
    assert replayed.returncode == 0, replayed.stderr[-2000:]
    report = json.loads(replayed.stdout.strip().splitlines()[-1])
    assert report["mode"] == "lockstep"
    assert report["actions"] >= ticks and report["agreement"] == 1.0, report
    assert report["refused"] == {}
    # the human report says the JSON's figures
    assert human.returncode == 0, human.stderr[-2000:]
    assert human.stdout.splitlines()[0] == (
        f"{bag} (lockstep): {report['agreeing']} of {report['actions']} recorded actions agree "
        f"(100.0%); {report['scans']} scans, refused: none"
    )
    # bag info counts what the recorder says it wrote
    info = _bag_info(bag)
    assert {t["topic"]: t["count"] for t in info["topics"] if t["count"]} == {
        k: n for k, n in counts.items() if k.startswith("/") and n
    }


def _bag_info(bag: Path, *args: str) -> dict[str, Any]:
    import json
    import subprocess

    from conftest import child_env, fusion_argv

    done = subprocess.run(
        fusion_argv("robot", "bag", "info", str(bag), "--json", *args),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    info: dict[str, Any] = json.loads(done.stdout)
    return info


def test_record_takes_its_domain_from_ros_domain_id_and_bag_info_counts_what_was_sent(
    router_endpoint: str, tmp_path: Path
) -> None:
    """Two ``fusion robot record`` processes on two ROS domains: one given by ROS_DOMAIN_ID,
    the other by --ros-domain-id over a ROS_DOMAIN_ID that names the first. A peer sends a
    different number of messages on each domain; each bag holds exactly its own domain's, as
    ``fusion robot record`` and ``fusion robot bag info`` say, in JSON and in text. A truncated
    copy of a bag is refused, naming its file."""
    import json
    import shutil
    import signal
    import subprocess

    from conftest import child_env, fusion_argv

    from fusionrl.robot.ros.bus import RosNode
    from fusionrl.robot.ros.cdr import encode_twist
    from fusionrl.robot.ros.names import CMD_VEL_QOS, SENSOR_DATA_QOS

    env_bag, opt_bag = tmp_path / "env-bag", tmp_path / "opt-bag"
    env_domain, opt_domain = 13, 14
    record = ["robot", "record", "--connect", router_endpoint]
    recorders = [
        subprocess.Popen(
            fusion_argv(*record, "--out-dir", str(env_bag), "--json"),
            env={**child_env(), "ROS_DOMAIN_ID": str(env_domain)},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
        subprocess.Popen(
            fusion_argv(*record, "--out-dir", str(opt_bag), "--ros-domain-id", str(opt_domain)),
            env={**child_env(), "ROS_DOMAIN_ID": str(env_domain)},  # the option wins
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        ),
    ]
    sent = {env_domain: {"/robot/scan": 5, "/cmd_vel": 3}, opt_domain: {"/robot/scan": 4}}
    settings = load_settings(None, {"zenoh": {"connect": (router_endpoint,)}})
    outputs = []
    try:
        with open_session(settings.zenoh) as session:
            nodes = [RosNode(session, name=f"peer{d}", domain_id=d, epoch=d) for d in sent]
            pubs = {
                (d, topic): node.publisher(
                    topic,
                    LASER_SCAN if topic.endswith("scan") else TWIST,
                    SENSOR_DATA_QOS if topic.endswith("scan") else CMD_VEL_QOS,
                )
                for node, d in zip(nodes, sent, strict=True)
                for topic in sent[d]
            }
            try:
                for (d, topic), pub in pubs.items():
                    wait_for(lambda pub=pub: pub.matching, 30.0, f"the recorder of {d}{topic}")
                first_ns = time.time_ns()
                for (d, topic), pub in pubs.items():
                    for k in range(sent[d][topic]):
                        if topic.endswith("scan"):
                            r = np.full(128, 1.0 + k, np.float32)
                            pub.put(
                                encode_laserscan(
                                    to_laserscan(
                                        r, capture_time_s=10.0 + k, frame_id="f", scan_time_s=0.1
                                    )
                                )
                            )
                        else:
                            pub.put(encode_twist(ACTION_TWISTS[k]))
                        time.sleep(0.05)
                last_ns = time.time_ns()
                time.sleep(1.0)  # the samples reach the recorders before they stop
            finally:
                for pub in pubs.values():
                    pub.close()
                for node in nodes:
                    node.close()
    finally:
        for rec in recorders:
            rec.send_signal(signal.SIGINT)
        for rec in recorders:
            outputs.append(rec.communicate(timeout=30))
    assert [r.returncode for r in recorders] == [0, 0], [err[-2000:] for _, err in outputs]
    result = json.loads(outputs[0][0])
    assert result["ros_domain_id"] == env_domain and result["bag"] == str(env_bag)
    assert result["messages"] == {**sent[env_domain], "dropped": 0}
    # the text says what the JSON would: the domain, the total and each topic's count
    text = outputs[1][0].splitlines()
    assert text[0] == f"recorded 4 messages on ROS domain {opt_domain} into {opt_bag}", text
    assert sorted(line.split() for line in text[1:]) == [["/robot/scan", "4"], ["dropped", "0"]]

    for bag, domain in ((env_bag, env_domain), (opt_bag, opt_domain)):
        info = _bag_info(bag)
        counts = {t["topic"]: t["count"] for t in info["topics"]}
        assert {k: n for k, n in counts.items() if n} == sent[domain], info
        assert set(counts) == {
            "/robot/scan",
            "/corner1/scan",
            "/corner2/scan",
            "/cmd_vel",
            "/robot/action",
        }
        assert info["messages"] == sum(sent[domain].values())
        # the recorder stamps each message with its arrival
        assert first_ns <= info["start_ns"] < info["end_ns"] <= last_ns + 1_000_000_000
        assert info["duration_s"] == pytest.approx((info["end_ns"] - info["start_ns"]) * 1e-9)
        assert info["size_bytes"] == sum(p.stat().st_size for p in bag.iterdir())
        assert info["storage"] == "mcap"

    def bag_info_text(path: Path) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            fusion_argv("robot", "bag", "info", str(path)),
            env=child_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )

    # text and JSON of bag info agree
    info = _bag_info(env_bag)
    done = bag_info_text(env_bag)
    assert done.returncode == 0, done.stderr
    lines = dict(line.split(":", 1) for line in done.stdout.splitlines() if not line[0].isspace())
    assert lines["Messages"].strip() == str(info["messages"])
    assert float(lines["Duration"].strip().removesuffix("s")) == pytest.approx(info["duration_s"])
    assert (
        lines["Start"]
        .strip()
        .endswith(f"({info['start_ns'] // 10**9}.{info['start_ns'] % 10**9:09d})")
    )
    topic_lines = [line for line in done.stdout.splitlines() if "Topic: " in line]
    assert [
        (line.split("Topic: ")[1].split(" |")[0], int(line.split("Count: ")[1].split(" |")[0]))
        for line in topic_lines
    ] == [(t["topic"], t["count"]) for t in info["topics"]]

    # a bag cut short (its recorder killed mid-write) is refused, naming the file
    cut = tmp_path / "cut"
    shutil.copytree(env_bag, cut)
    (mcap,) = cut.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    done = bag_info_text(cut)
    assert done.returncode == 2 and done.stdout == ""
    assert str(mcap) in done.stderr and "truncated" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
