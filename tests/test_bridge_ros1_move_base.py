"""move_base's action and RViz's topics of `rlnav bridge ros1`, against a real roscore with real
actionlib clients: a minimal stand-in robot (a rospy node that publishes only /odom and /scan,
integrating /cmd_vel, in an empty world or one with a wall) or the PyBullet one, the bridge, and
`rlnav planner` on Zenoh."""

from __future__ import annotations

import json
import shutil
import subprocess
import textwrap

import pytest

from conftest import REPO
from test_bridge_ros1 import RosCore, roscore, ros_python, start_py  # noqa: F401  (fixtures)

pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(shutil.which("roscore") is None,
                                 reason="roscore is not installed (Debian's ros-core; CI installs it)")]

# The robot: /odom and /scan at 20 Hz from /cmd_vel integrated (stopping when commands stop for
# 0.5 s, as a motor watchdog does); the scan sees the wall x = WALL_X for |y| < 1.5, if there is one.
ROBOT = textwrap.dedent("""
    import math, sys, time, numpy as np, rospy
    from geometry_msgs.msg import Twist, Quaternion
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan
    wall_x = float(sys.argv[1]) if len(sys.argv) > 1 else None
    rospy.init_node("tiny_robot", disable_signals=True)
    pub_odom = rospy.Publisher("/odom", Odometry, queue_size=1)
    pub_scan = rospy.Publisher("/scan", LaserScan, queue_size=1)
    cmd = {"v": 0.0, "w": 0.0, "at": -1e9}
    rospy.Subscriber("/cmd_vel", Twist, lambda m: cmd.update(v=m.linear.x, w=m.angular.z, at=time.monotonic()))
    x = y = yaw = 0.0
    dt, n = 0.05, 360
    beams = -math.pi + np.arange(n) * (2 * math.pi / n)
    t_next = time.monotonic()
    while not rospy.is_shutdown():
        t_next += dt
        time.sleep(max(0.0, t_next - time.monotonic()))
        fresh = time.monotonic() - cmd["at"] < 0.5
        v, w = (cmd["v"], cmd["w"]) if fresh else (0.0, 0.0)
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw = math.atan2(math.sin(yaw + w * dt), math.cos(yaw + w * dt))
        now = rospy.Time.now()
        o = Odometry(child_frame_id="base_footprint")
        o.header.stamp, o.header.frame_id = now, "odom"
        o.pose.pose.position.x, o.pose.pose.position.y = x, y
        o.pose.pose.orientation = Quaternion(0, 0, math.sin(yaw / 2), math.cos(yaw / 2))
        o.twist.twist.linear.x, o.twist.twist.angular.z = v, w
        pub_odom.publish(o)
        r = np.full(n, np.inf)
        if wall_x is not None:
            c = np.cos(beams + yaw)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = (wall_x - x) / c
            hit = (c > 1e-6) & (np.abs(y + d * np.sin(beams + yaw)) < 1.5) & (d <= 3.5)
            r[hit] = d[hit]
        s = LaserScan(angle_min=-math.pi, angle_max=float(beams[-1]), angle_increment=2 * math.pi / n,
                      range_min=0.12, range_max=3.5, scan_time=dt, ranges=r.tolist())
        s.header.stamp, s.header.frame_id = now, "base_scan"
        pub_scan.publish(s)
""")

# The user: actionlib SimpleActionClients on move_base, one step per line of argv[1] (JSON), each
# result printed as a JSON line; also what /move_base/status, the feedback and RViz's topics carried.
CLIENT = textwrap.dedent("""
    import json, math, sys, time, actionlib, rospy
    from actionlib_msgs.msg import GoalStatus, GoalStatusArray
    from geometry_msgs.msg import Quaternion
    from move_base_msgs.msg import MoveBaseAction, MoveBaseGoal
    from nav_msgs.msg import OccupancyGrid, Odometry, Path
    from visualization_msgs.msg import MarkerArray
    rospy.init_node("user", disable_signals=True)
    NAMES = {getattr(GoalStatus, k): k for k in dir(GoalStatus) if k.isupper() and isinstance(getattr(GoalStatus, k), int)}
    seen = {"status": set(), "feedback": 0, "local_plan": 0, "markers": set(), "global_plan": []}
    rospy.Subscriber("/rlnav/global_plan", Path, lambda m: seen["global_plan"].append(
        [[round(p.pose.position.x, 2), round(p.pose.position.y, 2)] for p in m.poses]))
    map_pub = rospy.Publisher("/map", OccupancyGrid, queue_size=1, latch=True)
    odom = {}
    rospy.Subscriber("/move_base/status", GoalStatusArray,
                     lambda m: seen["status"].update(NAMES[s.status] for s in m.status_list))
    rospy.Subscriber("/odom", Odometry, lambda m: odom.update(x=m.pose.pose.position.x, y=m.pose.pose.position.y,
                                                             v=m.twist.twist.linear.x))
    def on_plan(m):
        if len(m.poses) > 1 and m.header.frame_id == "odom":
            seen["local_plan"] += 1
    rospy.Subscriber("/rlnav/local_plan", Path, on_plan)
    rospy.Subscriber("/rlnav/markers", MarkerArray, lambda m: seen["markers"].update(
        mk.ns for mk in m.markers if mk.points or mk.type in (mk.ARROW, mk.TEXT_VIEW_FACING)))
    clients = [actionlib.SimpleActionClient("move_base", MoveBaseAction) for _ in range(2)]
    assert all(c.wait_for_server(rospy.Duration(60)) for c in clients)
    end = time.monotonic() + float(sys.argv[2])
    while not seen["local_plan"] and time.monotonic() < end:   # the planner has the robot's odom and scan
        time.sleep(0.05)
    def goal(x, y, frame="odom", yaw=0.0):
        g = MoveBaseGoal()
        g.target_pose.header.frame_id, g.target_pose.header.stamp = frame, rospy.Time.now()
        g.target_pose.pose.position.x, g.target_pose.pose.position.y = x, y
        g.target_pose.pose.orientation = Quaternion(0, 0, math.sin(yaw / 2), math.cos(yaw / 2))
        return g
    def fb(_):
        seen["feedback"] += 1
    def report(name, c, t0, **kw):
        print("RESULT " + json.dumps({"step": name, "state": NAMES[c.get_state()], "text": c.get_goal_status_text(),
                                      "s": round(time.monotonic() - t0, 2), "odom": odom, **kw}), flush=True)
    for step in json.loads(sys.argv[1]):
        name, a, b = step["name"], clients[0], clients[1]
        t0 = time.monotonic()
        if step["kind"] == "goal":
            a.send_goal(goal(*step["at"], **step.get("kw", {})), feedback_cb=fb)
            a.wait_for_result(rospy.Duration(step["wait"]))
            report(name, a, t0)
        elif step["kind"] == "preempt":
            a.send_goal(goal(*step["at"]), feedback_cb=fb)
            time.sleep(step["after"])
            b.send_goal(goal(*step["then"]), feedback_cb=fb)
            a.wait_for_result(rospy.Duration(10))
            report(name, a, t0)
            b.wait_for_result(rospy.Duration(step["wait"]))
            report(name + "_new", b, t0)
        elif step["kind"] == "sleep":
            time.sleep(step["s"])
        elif step["kind"] == "map":        # as map_server: a grid of 0.05 m cells, walls 100
            m = OccupancyGrid()
            m.header.frame_id, m.header.stamp = "odom", rospy.Time.now()
            (x0, y0), (x1, y1) = step["bounds"]
            m.info.resolution, m.info.width, m.info.height = 0.05, round((x1 - x0) / 0.05), round((y1 - y0) / 0.05)
            m.info.origin.position.x, m.info.origin.position.y, m.info.origin.orientation.w = x0, y0, 1.0
            data = [0] * (m.info.width * m.info.height)
            for (wx0, wy0), (wx1, wy1) in step["walls"]:
                for j in range(m.info.height):
                    for i in range(m.info.width):
                        cx, cy = x0 + (i + 0.5) * 0.05, y0 + (j + 0.5) * 0.05
                        if wx0 <= cx <= wx1 and wy0 <= cy <= wy1:
                            data[i + j * m.info.width] = 100
            m.data = data
            map_pub.publish(m)
            time.sleep(1.0)
        elif step["kind"] == "cancel":
            a.send_goal(goal(*step["at"]), feedback_cb=fb)
            time.sleep(step["after"])
            moving = abs(odom.get("v", 0.0))
            a.cancel_goal()
            a.wait_for_result(rospy.Duration(10))
            time.sleep(1.0)
            report(name, a, t0, moving=moving)
    time.sleep(0.5)
    print("SEEN " + json.dumps({k: sorted(v) if isinstance(v, set) else v for k, v in seen.items()}), flush=True)
""")


def run_client(procs, python, env, steps, timeout, ready_s=60.0) -> tuple[dict, dict, str]:
    """``ready_s``: how long the client waits for the planner's first local plan before its steps."""
    client = start_py(procs, python, ["-c", CLIENT, json.dumps(steps), str(ready_s)], env)
    try:
        out, _ = client.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        client.kill()
        out, _ = client.communicate()
    results = {r["step"]: r for r in (json.loads(ln[7:]) for ln in out.splitlines() if ln.startswith("RESULT "))}
    seen = [json.loads(ln[5:]) for ln in out.splitlines() if ln.startswith("SEEN ")]
    return results, (seen[-1] if seen else {}), out


def start_stack(procs, router, roscore, python, wall=None):
    robot = start_py(procs, python, ["-c", ROBOT] + ([str(wall)] if wall is not None else []), roscore.env)
    bridge = procs.start("bridge", "ros1", "--connect", router, "--profile", "burger_sim", env=roscore.env)
    planner = procs.start("planner", "--planner", "dwa", "--profile", "burger_sim", "--connect", router)
    return robot, bridge, planner


def test_move_base_action_on_a_minimal_robot(procs, router, roscore, ros_python):
    """Goals through actionlib: bad input rejected with its reason, success, preemption by another
    client's goal, cancel (the robot stops); /move_base/status, the feedback and RViz's local plan
    and markers read from the master."""
    robot, bridge, planner = start_stack(procs, router, roscore, ros_python)
    steps = [
        {"name": "nan", "kind": "goal", "at": [float("nan"), 0.0], "wait": 10},
        {"name": "frame", "kind": "goal", "at": [1.0, 0.0], "kw": {"frame": "camera"}, "wait": 10},
        {"name": "map_no_tf", "kind": "goal", "at": [1.0, 0.0], "kw": {"frame": "map"}, "wait": 10},
        {"name": "reach", "kind": "goal", "at": [1.0, 0.5], "wait": 30},
        {"name": "preempt", "kind": "preempt", "at": [-2.0, 2.0], "after": 1.0, "then": [0.0, -0.5], "wait": 30},
        {"name": "cancel", "kind": "cancel", "at": [3.0, 3.0], "after": 1.5},
    ]
    res, seen, out = run_client(procs, ros_python, roscore.env, steps, 150)
    assert bridge.poll() is None and planner.poll() is None and robot.poll() is None, out[-3000:]
    for name, why in (("nan", "non-finite"), ("frame", "'camera' is neither"), ("map_no_tf", "map -> odom")):
        assert res[name]["state"] == "REJECTED" and why in res[name]["text"], res.get(name, out[-3000:])
    r = res["reach"]
    assert r["state"] == "SUCCEEDED", (r, out[-3000:])
    assert abs(r["odom"]["x"] - 1.0) <= 0.25 and abs(r["odom"]["y"] - 0.5) <= 0.25, r
    assert res["preempt"]["state"] == "PREEMPTED" and "preempted" in res["preempt"]["text"], res["preempt"]
    r = res["preempt_new"]
    assert r["state"] == "SUCCEEDED" and abs(r["odom"]["x"]) <= 0.25 and abs(r["odom"]["y"] + 0.5) <= 0.25, r
    r = res["cancel"]
    assert r["state"] == "PREEMPTED" and r["moving"] > 0.1 and abs(r["odom"]["v"]) < 1e-6, r
    assert {"ACTIVE", "SUCCEEDED", "PREEMPTED", "REJECTED"} <= set(seen["status"]), seen
    assert seen["feedback"] > 10 and seen["local_plan"] > 5, seen
    assert {"action", "action_text"} <= set(seen["markers"]), seen     # an empty world: no returns


def test_move_base_unreachable_goal_is_aborted_with_its_reason(procs, router, roscore, ros_python):
    """A goal in a wall (the robot sees it; no map): the planner's replanning finds no path, and the
    goal ends ABORTED with that reason, the robot stopped short of the wall; the markers show the
    wall's returns and the planner's costmap."""
    robot, bridge, planner = start_stack(procs, router, roscore, ros_python, wall=1.5)
    steps = [{"name": "wall", "kind": "goal", "at": [1.6, 0.0], "wait": 40},
             # then a map with that wall across it, as map_server would publish it: the bridge plans
             # on it (navfn), so a goal behind the wall has no path at once, one beside it has one
             {"name": "map", "kind": "map", "bounds": [[-1.0, -1.5], [3.0, 1.5]], "walls": [[[1.5, -1.5], [1.7, 1.5]]]},
             {"name": "behind", "kind": "goal", "at": [2.5, 0.0], "wait": 10},
             {"name": "off_map", "kind": "goal", "at": [0.5, 4.0], "wait": 10},
             {"name": "beside", "kind": "goal", "at": [0.8, 1.0], "wait": 30}]
    res, seen, out = run_client(procs, ros_python, roscore.env, steps, 120)
    r = res.get("wall")
    assert r is not None, out[-3000:]
    assert r["state"] == "ABORTED" and "no_plan" in r["text"] and "inside a wall" in r["text"], r
    assert r["odom"]["x"] < 1.5 - 0.105 and abs(r["odom"]["v"]) < 1e-6, r
    print(f"unreachable: {r['state']} after {r['s']} s: {r['text']!r}")
    r = res["behind"]
    assert r["state"] == "ABORTED" and r["text"].startswith("no plan: no path") and r["s"] < 5, r
    assert res["off_map"]["state"] == "ABORTED" and "off the map" in res["off_map"]["text"], res["off_map"]
    r = res["beside"]
    assert r["state"] == "SUCCEEDED" and abs(r["odom"]["x"] - 0.8) <= 0.25 and abs(r["odom"]["y"] - 1.0) <= 0.25, r
    plan = seen["global_plan"][-1]
    assert plan[-1] == [0.8, 1.0] and all(x < 1.5 - 0.105 for x, _ in plan), plan
    assert {"scan", "obstacles", "action", "action_text"} <= set(seen["markers"]), seen
    assert bridge.poll() is None and planner.poll() is None


@pytest.mark.slow
def test_move_base_action_drives_the_pybullet_robot_through_scn1b(procs, router, roscore, ros_python, tmp_path):
    """The PyBullet stand-in publishing no plan nor goal (map -> odom on /tf): an actionlib goal in
    map, the straight path made by the bridge, TEB in lockstep around the box: SUCCEEDED, and the
    world says reached."""
    out_file = tmp_path / "outcome.json"
    procs.start("bridge", "ros1", "--connect", router, "--profile", "burger_sim", "--cmd-timeout", "60",
                env=roscore.env)
    robot = start_py(procs, ros_python, ["-m", "services.bridges.ros1.standin", "--scenario", "scn1b", "--no-goal",
                                         "--map-offset", "0.5", "-0.3", "0.0", "--lockstep", "--idle-repeat", "2",
                                         "--outcome-file", str(out_file)], roscore.env)
    procs.start("planner", "--planner", "teb", "--lockstep", "--profile", "burger_sim", "--connect", router)
    steps = [{"name": "sleep", "kind": "sleep", "s": 3.0},      # the robot's odom repeats every 2 s until then
             {"name": "scn1b", "kind": "goal", "at": [4.0, 0.0], "kw": {"frame": "map"}, "wait": 240}]
    res, seen, out = run_client(procs, ros_python, roscore.env, steps, 280, ready_s=0.0)
    r = res.get("scn1b")
    assert r is not None and r["state"] == "SUCCEEDED", (r, out[-3000:])
    robot.wait(30)
    world = json.loads(out_file.read_text())
    assert world["outcome"] == "reached", world
    assert seen["global_plan"] and seen["global_plan"][-1][-1] == [4.0, 0.0], seen["global_plan"][-1:]
    print(f"scn1b through move_base: {r['state']} after {r['s']} s; world: {world['outcome']} in "
          f"{world['time_s']:.1f} s, path {world['path_length_m']:.2f} m, min clearance {world['min_clearance_m']:.3f} m")
