"""QoS profiles as rosbag2 stores them (`offered_qos_profiles`), and its adaptation rules. No rclpy here.

A profile is a plain dict in rosbag2's metadata-version-9 form: history/reliability/durability/liveliness as
the rmw strings ('keep_last', 'reliable', 'transient_local', 'automatic', 'unknown', ...), durations as
{'sec', 'nsec'} with RMW_DURATION_INFINITE = {sec: 9223372036, nsec: 854775807}
(rosbag2_storage/src/rosbag2_storage/qos.cpp). Older bags (version <= 8) store the enums as integers; both parse.
"""

from __future__ import annotations

import yaml

INFINITE_NS = 2**63 - 1
# rmw enum values (rmw/types.h), index = integer value.
HISTORY = ["system_default", "keep_last", "keep_all", "unknown"]
RELIABILITY = ["system_default", "reliable", "best_effort", "unknown", "best_available"]
DURABILITY = ["system_default", "transient_local", "volatile", "unknown", "best_available"]
LIVELINESS = ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available"]
_ENUMS = {"history": HISTORY, "reliability": RELIABILITY, "durability": DURABILITY, "liveliness": LIVELINESS}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
# Foxy-era "infinite" values that rosbag2 maps to RMW_DURATION_INFINITE on read.
_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF), divmod(INFINITE_NS, 10**9)}


def duration_dict(ns: int) -> dict:
    sec, nsec = divmod(int(ns), 10**9)
    return {"sec": sec, "nsec": nsec}


def duration_ns(d: dict) -> int:
    sec, nsec = int(d.get("sec", 0)), int(d.get("nsec", 0))
    if (sec, nsec) in _FOXY_INFINITE:
        return INFINITE_NS
    return min(sec * 10**9 + nsec, INFINITE_NS)


def enum_name(kind: str, value) -> str:
    """An rmw enum as its string; accepts the int (metadata <= 8) or the string (>= 9)."""
    names = _ENUMS[kind]
    if isinstance(value, bool):
        raise ValueError(f"QoS {kind}: {value!r} is not an enum value")
    if isinstance(value, int):
        if not 0 <= value < len(names):
            raise ValueError(f"QoS {kind}: integer {value} out of range")
        return names[value]
    value = str(value).strip().lower()
    if value not in names:
        raise ValueError(f"QoS {kind}: unknown value {value!r} (expected one of {names})")
    return value


def make_profile(
    history="keep_last",
    depth=10,
    reliability="reliable",
    durability="volatile",
    deadline_ns=0,
    lifespan_ns=0,
    liveliness="system_default",
    liveliness_lease_duration_ns=0,
    avoid_ros_namespace_conventions=False,
) -> dict:
    """One profile in rosbag2's key order (enums as ints or strings, durations in ns)."""
    return {
        "history": enum_name("history", history),
        "depth": int(depth),
        "reliability": enum_name("reliability", reliability),
        "durability": enum_name("durability", durability),
        "deadline": duration_dict(deadline_ns),
        "lifespan": duration_dict(lifespan_ns),
        "liveliness": enum_name("liveliness", liveliness),
        "liveliness_lease_duration": duration_dict(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def normalize(profile: dict) -> dict:
    """A parsed profile (any version) in the version-9 form of make_profile."""
    return make_profile(
        history=profile.get("history", "keep_last"),
        depth=profile.get("depth", 0),
        reliability=profile.get("reliability", "reliable"),
        durability=profile.get("durability", "volatile"),
        deadline_ns=duration_ns(profile.get("deadline", {})),
        lifespan_ns=duration_ns(profile.get("lifespan", {})),
        liveliness=profile.get("liveliness", "system_default"),
        liveliness_lease_duration_ns=duration_ns(profile.get("liveliness_lease_duration", {})),
        avoid_ros_namespace_conventions=profile.get("avoid_ros_namespace_conventions", False),
    )


def dump_profiles(profiles: list[dict]) -> str:
    """The YAML string rosbag2 writes into the channel metadata `offered_qos_profiles` (a block sequence)."""
    if not profiles:
        return ""
    return yaml.safe_dump([normalize(p) for p in profiles], sort_keys=False, default_flow_style=False)


def parse_profiles(value) -> list[dict]:
    """Profiles from a channel-metadata string or a metadata.yaml entry (string or list); '' -> []."""
    if value is None or value == "":
        return []
    data = yaml.safe_load(value) if isinstance(value, str) else value
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError(f"offered_qos_profiles is not a sequence: {str(value)[:80]!r}")
    return [normalize(p) for p in data]


def adapt_request_to_offers(offers: list[dict]) -> dict:
    """The subscription profile the recorder asks for (rosbag2 Rosbag2QoS::adapt_request_to_offers):
    reliable only if every publisher offers reliable, transient local only if every one does."""
    offers = [normalize(o) for o in offers]
    reliable = bool(offers) and all(o["reliability"] == "reliable" for o in offers)
    latched = bool(offers) and all(o["durability"] == "transient_local" for o in offers)
    return make_profile(
        history="keep_last",
        depth=10,
        reliability="reliable" if reliable else "best_effort",
        durability="transient_local" if latched else "volatile",
    )


def adapt_offer_to_recorded(offers: list[dict]) -> dict:
    """The publisher profile the player offers (Rosbag2QoS::adapt_offer_to_recorded_offers): the recorded one
    with default history (keep last 10) when all recorded offers agree on the compatibility policies, else the
    default (reliable, volatile, keep last 10)."""
    offers = [normalize(o) for o in offers]
    default = make_profile()
    if not offers:
        return default
    keys = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")
    if all(all(o[k] == offers[0][k] for k in keys) for o in offers[1:]):
        result = dict(offers[0])
        result["history"], result["depth"] = "keep_last", 10
        return result
    return default
