"""nav2_msgs' FollowPath and NavigateToPose actions and action_msgs' CancelGoal service as rosbags types.

rosbags ships the messages of each distribution but no actions or services, so they are registered
here from their definitions: nav2_msgs' ``.action`` files as docs.ros.org publishes them for Humble
and Jazzy (``/en/<distro>/p/nav2_msgs/action/<Name>.html``), action_msgs' ``CancelGoal.srv``, and the
types rosidl generates from an action (rosidl's design article on actions):

- ``<A>_Goal``, ``<A>_Result``, ``<A>_Feedback``: the three parts of the ``.action`` file;
- ``<A>_SendGoal`` (a service): request ``goal_id`` (unique_identifier_msgs/UUID) + ``goal``, response
  ``accepted`` + ``stamp``; ``<A>_GetResult``: request ``goal_id``, response ``status`` (int8) + ``result``;
- ``<A>_FeedbackMessage``: ``goal_id`` + ``feedback``.

Jazzy keys rmw_zenoh's services by the service's RIHS01 type hash, that of a struct of its
``request_message``, ``response_message`` and ``event_message`` (``<S>_Event``: service_msgs'
ServiceEventInfo and the request and response as sequences of at most one). rosbags' own
ServiceEventInfo reads ``client_gid`` as ``char[16]``; rosidl describes it as ``uint8[16]``, which is
what gives rmw_zenoh's published hash of example_interfaces/srv/AddTwoInts (tests/test_bridge_ros2_actions.py).
Constants and comments are not in the hash nor on the wire; the Jazzy texts are the current ones
(``error_msg`` included), whose fields a Jazzy robot's rosidl hashes alike.
"""

from __future__ import annotations

from rosbags.typesys import get_types_from_msg

FOLLOW_PATH, NAVIGATE_TO_POSE = "nav2_msgs/action/FollowPath", "nav2_msgs/action/NavigateToPose"
CANCEL_GOAL = "action_msgs/srv/CancelGoal"

# The .action files: goal --- result --- feedback.
ACTIONS = {
    "humble": {
        FOLLOW_PATH: """
#goal definition
nav_msgs/Path path
string controller_id
string goal_checker_id
---
#result definition
std_msgs/Empty result
---
#feedback definition
float32 distance_to_goal
float32 speed
""",
        NAVIGATE_TO_POSE: """
#goal definition
geometry_msgs/PoseStamped pose
string behavior_tree
---
#result definition
std_msgs/Empty result
---
#feedback definition
geometry_msgs/PoseStamped current_pose
builtin_interfaces/Duration navigation_time
builtin_interfaces/Duration estimated_time_remaining
int16 number_of_recoveries
float32 distance_remaining
""",
    },
    "jazzy": {
        FOLLOW_PATH: """
#goal definition
nav_msgs/Path path
string controller_id
string goal_checker_id
string progress_checker_id
---
#result definition

# Error codes
# Note: The expected priority order of the errors should match the message order
uint16 NONE=0
uint16 UNKNOWN=100
uint16 INVALID_CONTROLLER=101
uint16 TF_ERROR=102
uint16 INVALID_PATH=103
uint16 PATIENCE_EXCEEDED=104
uint16 FAILED_TO_MAKE_PROGRESS=105
uint16 NO_VALID_CONTROL=106
uint16 CONTROLLER_TIMED_OUT=107

std_msgs/Empty result
uint16 error_code
string error_msg
---
#feedback definition
float32 distance_to_goal
float32 speed
""",
        NAVIGATE_TO_POSE: """
#goal definition
geometry_msgs/PoseStamped pose
string behavior_tree
---
#result definition

# Error codes
# Note: The expected priority order of the errors should match the message order
uint16 NONE=0
uint16 UNKNOWN=9000
uint16 FAILED_TO_LOAD_BEHAVIOR_TREE=9001
uint16 TF_ERROR=9002

uint16 error_code
string error_msg
---
#feedback definition
geometry_msgs/PoseStamped current_pose
builtin_interfaces/Duration navigation_time
builtin_interfaces/Duration estimated_time_remaining
int16 number_of_recoveries
float32 distance_remaining
""",
    },
}

CANCEL_GOAL_SRV = """
# Cancel one or more goals with the following policy:
# - If the goal ID is zero and timestamp is zero, cancel all goals.
# - If the goal ID is zero and timestamp is not zero, cancel all goals accepted at or before the timestamp.
# - If the goal ID is not zero and timestamp is zero, cancel the goal with the given ID regardless of the
#   time it was accepted.
# - If the goal ID is not zero and timestamp is not zero, cancel the goal with the given ID and all
#   goals accepted at or before the timestamp.
action_msgs/GoalInfo goal_info
---
int8 ERROR_NONE=0
int8 ERROR_REJECTED=1
int8 ERROR_UNKNOWN_GOAL_ID=2
int8 ERROR_GOAL_TERMINATED=3
int8 return_code
action_msgs/GoalInfo[] goals_canceling
"""

# As rosidl describes it for type hashes (see the module's docstring).
SERVICE_EVENT_INFO = """
uint8 REQUEST_SENT=0
uint8 REQUEST_RECEIVED=1
uint8 RESPONSE_SENT=2
uint8 RESPONSE_RECEIVED=3
uint8 event_type
builtin_interfaces/Time stamp
uint8[16] client_gid
int64 sequence_number
"""


def _named(text: str, name: str) -> dict:
    """One type from a definition, kept under ``name`` (rosbags would file ``pkg/srv/X`` as ``pkg/srv/msg/X``)."""
    def fix(x):
        if isinstance(x, str):
            return x.replace("/srv/msg/", "/srv/")
        if isinstance(x, (tuple, list)):
            return type(x)(fix(i) for i in x)
        return x
    return {fix(k): fix(v) for k, v in get_types_from_msg(text, name).items()}


def service_types(name: str, request: str, response: str, with_event: bool) -> dict:
    """``<name>_Request``, ``_Response`` and, for the type hash, ``_Event`` and ``<name>`` itself."""
    types = {**_named(request, f"{name}_Request"), **_named(response, f"{name}_Response")}
    if with_event:
        types.update(_named(f"service_msgs/ServiceEventInfo info\n{name}_Request[<=1] request\n"
                            f"{name}_Response[<=1] response\n", f"{name}_Event"))
        types.update(_named(f"{name}_Request request_message\n{name}_Response response_message\n"
                            f"{name}_Event event_message\n", name))
    return types


def action_types(name: str, text: str, with_event: bool) -> dict:
    goal, result, feedback = text.split("\n---\n")
    types = {**_named(goal, f"{name}_Goal"), **_named(result, f"{name}_Result"),
             **_named(feedback, f"{name}_Feedback")}
    uuid = "unique_identifier_msgs/UUID goal_id\n"
    types.update(service_types(f"{name}_SendGoal", f"{uuid}{name}_Goal goal\n",
                               "bool accepted\nbuiltin_interfaces/Time stamp\n", with_event))
    types.update(service_types(f"{name}_GetResult", uuid, f"int8 status\n{name}_Result result\n", with_event))
    types.update(_named(f"{uuid}{name}_Feedback feedback\n", f"{name}_FeedbackMessage"))
    return types


def register(store, distro: str) -> None:
    """Add the actions (and CancelGoal) of ``distro`` to a rosbags type store."""
    hashed = distro != "humble"          # Humble has no type hashes, nor service_msgs
    types = {}
    if hashed:
        store.fielddefs.pop("service_msgs/msg/ServiceEventInfo", None)
        types.update(_named(SERVICE_EVENT_INFO, "service_msgs/msg/ServiceEventInfo"))
    req, resp = CANCEL_GOAL_SRV.split("\n---\n")
    types.update(service_types(CANCEL_GOAL, req, resp, hashed))
    for name, text in ACTIONS[distro].items():
        types.update(action_types(name, text, hashed))
    store.register(types)
