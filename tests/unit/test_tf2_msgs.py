"""Our tf2_msgs (src/tf2_msgs, built because tf2_msgs is not on PyPI) is stock ROS 2 Jazzy's: the same type names
and RIHS01 type hashes, so stock tf listeners, RViz, Foxglove and rosbag2 take our /tf and /tf_static.

Run: scripts/run.sh python -m pytest tests/unit/test_tf2_msgs.py -q
"""

import copy
import hashlib
import json
from pathlib import Path

from ament_index_python.packages import get_package_share_directory

# From stock ROS 2 Jazzy (tf2_msgs 0.36, ros2/geometry2 branch jazzy): the hash its generated code carries.
STOCK_TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
SRC = Path(__file__).resolve().parents[2] / "src" / "tf2_msgs"


def rihs01(type_description_msg: dict) -> str:
    """The RIHS01 hash of a type description (REP 2011, as rosidl_generator_type_description computes it): the
    SHA-256 of its JSON without the fields' default values, separators (', ', ': ') and keys in their order."""
    hashable = copy.deepcopy(type_description_msg)
    for td in (hashable["type_description"], *hashable["referenced_type_descriptions"]):
        for field in td["fields"]:
            field.pop("default_value", None)
    text = json.dumps(hashable, ensure_ascii=True, allow_nan=False, indent=None, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def generated(name: str) -> dict:
    share = Path(get_package_share_directory("tf2_msgs"))
    return json.loads((share / "msg" / f"{name}.json").read_text())


def test_tf_message_type_hash_is_stock_jazzys():
    data = generated("TFMessage")
    hashes = {h["type_name"]: h["hash_string"] for h in data["type_hashes"]}
    assert hashes["tf2_msgs/msg/TFMessage"] == STOCK_TF_MESSAGE_HASH
    # and the description it came from hashes to it under the RIHS01 rules (not just a copied string)
    assert rihs01(data["type_description_msg"]) == STOCK_TF_MESSAGE_HASH
    fields = data["type_description_msg"]["type_description"]["fields"]
    assert [(f["name"], f["type"]["nested_type_name"]) for f in fields] == [
        ("transforms", "geometry_msgs/msg/TransformStamped")
    ]


def test_rihs01_rule_reproduces_every_generated_hash():
    """The rule above against the generator's hashes of every type TFMessage and TF2Error refer to."""
    for name in ("TFMessage", "TF2Error"):
        data = generated(name)
        desc = data["type_description_msg"]
        by_name = {td["type_name"]: td for td in desc["referenced_type_descriptions"]}
        for entry in data["type_hashes"]:
            type_name = entry["type_name"]
            if type_name == desc["type_description"]["type_name"]:
                sub = desc
            else:  # a referenced type on its own, with the types it refers to
                sub = {"type_description": by_name[type_name], "referenced_type_descriptions": []}
                refs = _references(by_name, type_name)
                sub["referenced_type_descriptions"] = [by_name[n] for n in sorted(refs)]
            assert rihs01(sub) == entry["hash_string"], type_name


def _references(by_name: dict, type_name: str) -> set:
    out, todo = set(), [type_name]
    while todo:
        for f in by_name[todo.pop()]["fields"]:
            nested = f["type"]["nested_type_name"]
            if nested and nested not in out:
                out.add(nested)
                todo.append(nested)
    return out


def test_definitions_are_the_stock_text():
    assert (SRC / "msg" / "TFMessage.msg").read_text() == "geometry_msgs/TransformStamped[] transforms\n"
    assert (SRC / "msg" / "TF2Error.msg").read_text() == (
        "uint8 NO_ERRORS = 0\nuint8 LOOKUP_ERROR = 1\nuint8 CONNECTIVITY_ERROR = 2\nuint8 EXTRAPOLATION_ERROR = 3\n"
        "uint8 INVALID_ARGUMENT_ERROR = 4\nuint8 TIMEOUT_ERROR = 5\nuint8 TRANSFORM_ERROR = 6\n\n"
        "uint8 error\nstring error_string\n"
    )
    from tf2_msgs.msg import TF2Error, TFMessage

    assert TF2Error.TRANSFORM_ERROR == 6 and TFMessage().transforms == []
