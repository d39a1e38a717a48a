"""``rlnav acl --robots N``: the robot-facing Zenoh router's config (TLS, mutual authentication, access
control) for robot0 .. robot<N-1>; deploy/zenoh/router.json5 is its output for two robots.

Everything is denied that the file does not allow. The certificate of robot<k> (CN ``robot<k>``, or
``planner-robot<k>`` for its planner) may publish under ``rlnav/robot<k>/**`` only; the services keep
what they had. Certificates: ``deploy/zenoh/make-certs.sh --robots N``.
"""

from __future__ import annotations

import json
import sys

from rlnav.runtime import atomic_write
from rlnav.up import robot_count, robot_names

SERVICES = ("router", "sim", "planner", "dashboard", "bridge", "robot")
# routerb: a router that relays a worker host to this one (docs/reliability.md, scale-out)
WORKERS = ("worker", "trainer", "routerb")
VIEWERS = ("viewer",)

# What a session sends to publish or serve, and what it sends to read.
WRITE = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]
READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
ALL = [*WRITE, *READ, "query"]


def add_arguments(p) -> None:
    p.add_argument("--robots", required=True, metavar="N", help="robots robot0..robot<N-1>, one identity each")
    p.add_argument("--out", default=None, help="the file to write (default: standard output)")
    p.add_argument("--services", default=",".join(SERVICES), metavar="CN,...",
                   help=f"identities that may do anything (default {','.join(SERVICES)})")
    p.add_argument("--workers", default=",".join(WORKERS), metavar="CN,...",
                   help=f"identities that may do anything but drive and send weights (default {','.join(WORKERS)})")
    p.add_argument("--viewers", default=",".join(VIEWERS), metavar="CN,...",
                   help=f"identities that may subscribe only (default {','.join(VIEWERS)})")


def robot_names_of(robot: str) -> list[str]:
    """The certificate common names of one robot's identity."""
    return [robot, f"planner-{robot}"]


def render(n: int, services=SERVICES, workers=WORKERS, viewers=VIEWERS) -> str:
    """The router's config for robots robot0..robot<n-1>, as JSON5 text."""
    robots = robot_names(n)
    groups = {"services": list(services), "workers": list(workers), "viewers": list(viewers)}
    seen: dict[str, str] = {}
    for group, names in [*groups.items(), *((r, robot_names_of(r)) for r in robots)]:
        for cn in names:
            if cn in seen:
                raise ValueError(f"the name {cn!r} is in both {seen[cn]} and {group}")
            seen[cn] = group

    def j(obj) -> str:
        return json.dumps(obj, separators=(", ", ": "))

    def rule(id_, permission, flows, messages, keys) -> str:
        return (f'      {{ id: {j(id_)}, permission: "{permission}", flows: {j(flows)},\n'
                f'        messages: {j(messages)},\n        key_exprs: {j(keys)} }},')

    rules = [
        "      // every identity: what it subscribes to, the answers to its queries, the others' declarations",
        rule("receive", "allow", ["egress"], ALL, ["**"]),
        rule("subscribe", "allow", ["ingress"], READ, ["**"]),
        rule("query", "allow", ["ingress"], ["query"], ["**"]),
        rule("publish", "allow", ["ingress"], WRITE, ["**"]),
        "      // a deny takes precedence over an allow: workers publish anything but these",
        rule("no-driving", "deny", ["ingress"], ["put", "delete"],
             ["rlnav/*/cmd_vel", "rlnav/*/estop", "rlnav/trainer/weights"]),
        "      // one rule per robot: a key expression cannot name the identity that sends on it",
        *(rule(f"publish-{r}", "allow", ["ingress"], WRITE, [f"rlnav/{r}/**"]) for r in robots),
    ]
    subjects = [
        f'      {{ id: "services", cert_common_names: {j(groups["services"])} }},',
        "      // links without TLS: only those this router makes or an operator adds (a local trainer on",
        "      // loopback, Compose's link to the services' router), trusted like the plain router they reach",
        '      { id: "plain-links", link_protocols: ["tcp"] },',
        f'      {{ id: "workers", cert_common_names: {j(groups["workers"])} }},',
        f'      {{ id: "viewers", cert_common_names: {j(groups["viewers"])} }},',
        *(f'      {{ id: "{r}", cert_common_names: {j(robot_names_of(r))} }},' for r in robots),
    ]
    everyone = ["services", "plain-links", "workers", "viewers", *robots]
    policies = [
        f'      {{ rules: ["receive", "subscribe"], subjects: {j(everyone)} }},',
        '      { rules: ["query", "publish"], subjects: ["services", "plain-links", "workers"] },',
        '      { rules: ["no-driving"], subjects: ["workers"] },',
        *(f'      {{ rules: ["query", "publish-{r}"], subjects: ["{r}"] }},' for r in robots),
    ]
    return f"""\
// rlnav's Zenoh router for robots and remote services: TLS only, mutual authentication, access control.
// Written by `rlnav acl --robots {n}` (robot0..robot{n - 1}); write it again for another fleet.
// Run:  RLNAV_ZENOH_CONFIG=deploy/zenoh/router.json5 rlnav router --listen tls/0.0.0.0:7447
// (rlnav's --listen replaces listen/endpoints below.) Certificates: deploy/zenoh/make-certs.sh.
// Relative paths are taken from the working directory of the process.
{{
  mode: "router",
  listen: {{ endpoints: ["tls/0.0.0.0:7447"] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{
    link: {{
      tls: {{
        root_ca_certificate: "tls/ca.pem",        // the CA that signed every service's certificate
        listen_certificate: "tls/router.pem",
        listen_private_key: "tls/router-key.pem",
        enable_mtls: true,                         // a client without a certificate from that CA cannot connect
        verify_name_on_connect: true,
      }},
    }},
  }},
  // What each identity (the CN of its certificate) may do; what no policy allows is denied, so a
  // certificate whose CN this file does not name may do nothing. A robot's identity (robot<k>, or
  // planner-robot<k> for its planner) may publish its own robot's keys only: it drives no other
  // robot and sends nothing under rlnav/trainer or rlnav/eval. Viewers only subscribe.
  access_control: {{
    enabled: true,
    default_permission: "deny",
    rules: [
{chr(10).join(rules)}
    ],
    subjects: [
{chr(10).join(subjects)}
    ],
    policies: [
{chr(10).join(policies)}
    ],
  }},
}}
"""


def _names(text: str) -> list[str]:
    return [x.strip() for x in str(text).split(",") if x.strip()]


def run(args) -> int:
    try:
        text = render(robot_count(args.robots), _names(args.services), _names(args.workers), _names(args.viewers))
    except ValueError as e:
        print(f"rlnav acl: {e}", file=sys.stderr)
        return 2
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        atomic_write(args.out, text.encode())
    except OSError as e:
        print(f"rlnav acl: cannot write {args.out}: {e.strerror or e}", file=sys.stderr)
        return 2
    print(f"rlnav acl: wrote {args.out} (robots robot0..robot{robot_count(args.robots) - 1})", file=sys.stderr)
    return 0
