"""The Fast DDS profile ``backlash run`` exports (``orchestration.FASTDDS_PROFILES``): Fast DDS
parses every element of it, and reliable messages still get through under it."""
import os
import subprocess
import sys

from backlash_tools.orchestration import FASTDDS_PROFILES, node_env, use_fastdds_profile

from support import domain_id

# A child process: a reliable publisher and subscription in one node, 20 messages, all received.
_PROBE = """
import time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
ctx = rclpy.Context()
rclpy.init(context=ctx)
node = rclpy.create_node("profile_probe", context=ctx)
qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
got = []
sub = node.create_subscription(String, "profile_probe", lambda m: got.append(m.data), qos)
pub = node.create_publisher(String, "profile_probe", qos)
ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
ex.add_node(node)
t_end = time.monotonic() + 20
while pub.get_subscription_count() < 1 and time.monotonic() < t_end:
    ex.spin_once(timeout_sec=0.01)
for i in range(20):
    pub.publish(String(data=str(i)))
while len(got) < 20 and time.monotonic() < t_end:
    ex.spin_once(timeout_sec=0.01)
print("received", len(got), flush=True)
node.destroy_node()
rclpy.try_shutdown(context=ctx)
"""


def _probe(tmp_path, text: str | None = None) -> str:
    env, _ = node_env(domain_id())
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    use_fastdds_profile(env, tmp_path)
    if text is not None:
        with open(env["FASTRTPS_DEFAULT_PROFILES_FILE"], "w") as f:
            f.write(text)
    r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout + r.stderr


def test_the_profile_is_written_where_the_run_points_fast_dds(tmp_path):
    env = {}
    use_fastdds_profile(env, tmp_path)
    path = env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    assert os.path.dirname(path) == str(tmp_path)
    with open(path) as f:
        assert f.read() == FASTDDS_PROFILES
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/somewhere/mine.xml"}
    use_fastdds_profile(mine, tmp_path)                 # a profile the user names is kept
    assert mine == {"FASTRTPS_DEFAULT_PROFILES_FILE": "/somewhere/mine.xml"}


def test_fast_dds_parses_the_profile_and_delivers_under_it(tmp_path):
    out = _probe(tmp_path)
    assert "XMLPARSER" not in out, out
    assert "received 20" in out, out


def test_a_misspelt_element_would_be_reported(tmp_path):
    # the check above can fail: Fast DDS names an element it does not know
    assert "<nackSupressionDuration>" in FASTDDS_PROFILES
    bad = FASTDDS_PROFILES.replace("nackSupressionDuration>", "nackSuppressionDuration>")
    out = _probe(tmp_path, bad)
    assert "XMLPARSER" in out and "nackSuppressionDuration" in out, out
