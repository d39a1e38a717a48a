"""ROS 2 on Zenoh, without ROS 2: CDR with rosbags, and the two ways ROS 2 topics become Zenoh keys.

- ``zenoh-bridge-ros2dds`` (the default): the key is the ROS name without its leading ``/`` (a relative
  name under the bridge's namespace when it has one: ``bot1/scan``); the payload is the CDR bytes with their
  4-byte encapsulation header; no attachment.
- ``rmw_zenoh`` (ros2/rmw_zenoh ``docs/design.md``): the key is
  ``<domain>/<name>/<pkg>::msg::dds_::<Type>_/<RIHS01 type hash>``; every sample carries a 33-byte
  attachment (int64 sequence number, int64 source timestamp in ns, one byte GID length 16, the 16-byte
  GID, all little endian); and each node, publisher and subscription declares a liveliness token
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``
  (names mangled: ``/`` -> ``%``, empty -> ``%``), which is how ``ros2 topic list`` sees the node.

No I/O here: ``node.py`` opens the sessions.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

from rosbags.typesys import Stores, get_typestore

from services.bridges.core import ROS2_LAYOUTS, ros_name
from services.bridges.ros2 import nav2_types

LAYOUTS = ROS2_LAYOUTS
STORES = {"jazzy": Stores.ROS2_JAZZY, "humble": Stores.ROS2_HUMBLE}
ADMIN_SPACE = "@ros2_lv"
# rmw_zenoh's compact QoS for the default profile: reliable, volatile, keep last 10.
DEFAULT_QOS = "::,10:,:,:,,"
ATTACHMENT = struct.Struct("<qqB16s")   # 8 + 8 + 1 + 16 = 33 bytes
CDR_LE_HEADER = b"\x00\x01\x00\x00"

SCAN, ODOM, PATH, POSE, TF = ("sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry", "nav_msgs/msg/Path",
                              "geometry_msgs/msg/PoseStamped", "tf2_msgs/msg/TFMessage")
TWIST, TWIST_STAMPED, STRING = "geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped", "std_msgs/msg/String"
MAP, GOAL_STATUS_ARRAY = "nav_msgs/msg/OccupancyGrid", "action_msgs/msg/GoalStatusArray"


class WireError(ValueError):
    """A sample that is not a CDR message of the expected type."""


def full_name(namespace: str, topic: str) -> str:
    """``scan`` with namespace ``bot1`` -> ``/bot1/scan``; ``/map`` stays ``/map`` (ROS's resolution)."""
    return ros_name(namespace, topic)


def dds_type(typename: str) -> str:
    """``sensor_msgs/msg/LaserScan`` -> ``sensor_msgs::msg::dds_::LaserScan_`` (the DDS type name)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    return name.replace("/", "%") if name.strip("/") else "%"


class Codec:
    """CDR through a rosbags type store of one ROS 2 distribution."""

    def __init__(self, distro: str = "jazzy"):
        self.distro = distro
        self.store = get_typestore(STORES[distro])
        nav2_types.register(self.store, distro)     # FollowPath, NavigateToPose, CancelGoal
        self.types = self.store.types

    def type_hash(self, typename: str) -> str:
        # Humble predates REP-2011 type hashes; its rmw_zenoh writes this in their place.
        return self.store.hash_rihs01(typename) if self.distro != "humble" else "TypeHashNotSupported"

    def serialize(self, msg, typename: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, typename))

    def deserialize(self, data: bytes, typename: str):
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise WireError(f"{typename}: no CDR encapsulation header")
        try:
            return self.store.deserialize_cdr(data, typename)
        except Exception as e:  # rosbags raises struct, index, unicode and its own errors on junk
            raise WireError(f"{typename}: {type(e).__name__}: {e}") from None


@dataclass
class Endpoint:
    """One topic of the bridge on the ROS 2 side."""
    topic: str                 # fully qualified ROS name, e.g. /scan or /bot1/scan
    typename: str              # e.g. sensor_msgs/msg/LaserScan
    kind: str                  # "MP" (we publish), "MS" (we subscribe) or "SS" (we serve)
    entity_id: int = 0
    seq: int = 0               # rmw_zenoh sequence number of our last sample
    gid: bytes = b"\x00" * 16


class Layout:
    """Keys, attachments and liveliness tokens of one key layout."""

    def __init__(self, name: str, codec: Codec, domain: int = 0, namespace: str = "",
                 node: str = "rlnav_bridge", zid: str = "0"):
        if name not in LAYOUTS:
            raise ValueError(f"unknown layout {name!r}; known: {', '.join(LAYOUTS)}")
        self.name, self.codec, self.domain, self.namespace = name, codec, domain, namespace
        self.node, self.zid = node, zid
        self.node_id = 0
        self._next_entity = 1

    @property
    def rmw(self) -> bool:
        return self.name == "rmw_zenoh"

    def endpoint(self, topic: str, typename: str, kind: str) -> Endpoint:
        ep = Endpoint(full_name(self.namespace, topic), typename, kind, self._next_entity)
        self._next_entity += 1
        if self.rmw:  # the GID identifies the endpoint; derive it from its token, as ros-z does
            ep.gid = hashlib.sha256(self.endpoint_token(ep).encode()).digest()[:16]
        return ep

    def key(self, ep: Endpoint) -> str:
        name = ep.topic.strip("/")
        if not self.rmw:
            return name
        return f"{self.domain}/{name}/{dds_type(ep.typename)}/{self.codec.type_hash(ep.typename)}"

    def subscribe_key(self, ep: Endpoint) -> str:
        """What we subscribe to (or serve): any type hash in rmw_zenoh (a distro's hash may differ from ours)."""
        if not self.rmw:
            return self.key(ep)
        return f"{self.domain}/{ep.topic.strip('/')}/{dds_type(ep.typename)}/*"

    def attachment(self, ep: Endpoint, stamp_ns: int) -> bytes | None:
        if not self.rmw:
            return None
        ep.seq += 1
        return ATTACHMENT.pack(ep.seq, int(stamp_ns), 16, ep.gid)

    def reply_attachment(self, request_attachment: bytes | None, stamp_ns: int) -> bytes | None:
        """A service reply's: rmw_zenoh echoes the request's sequence number and client GID (the
        client matches the reply by them) with the reply's own timestamp; zenoh-bridge-ros2dds needs none."""
        if not self.rmw:
            return None
        seq, _, gid = parse_attachment(request_attachment)
        return ATTACHMENT.pack(seq, int(stamp_ns), 16, gid)

    # ------------------------------------------------------------ liveliness (rmw_zenoh only)

    def _node_part(self) -> str:
        return f"%/{mangle('/' + self.namespace.strip('/'))}/{self.node}"

    def node_token(self) -> str:
        return f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.node_id}/{self.node_id}/NN/{self._node_part()}"

    def endpoint_token(self, ep: Endpoint) -> str:
        return (f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.node_id}/{ep.entity_id}/{ep.kind}/"
                f"{self._node_part()}/{mangle(ep.topic)}/{dds_type(ep.typename)}/"
                f"{self.codec.type_hash(ep.typename)}/{DEFAULT_QOS}")


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an rmw_zenoh attachment."""
    if data is None or len(data) != ATTACHMENT.size:
        raise WireError(f"rmw_zenoh attachment must be {ATTACHMENT.size} bytes")
    seq, ts, n, gid = ATTACHMENT.unpack(data)
    if n != 16:
        raise WireError("rmw_zenoh attachment GID length is not 16")
    return seq, ts, gid
