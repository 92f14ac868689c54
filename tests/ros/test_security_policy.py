"""security/ros2_pilco_policy.xml: valid sros2 policy, and it allows what the running nodes do.

The policy is read as sros2 reads it (policy format 0.2.0; a relative name is in the profile's
namespace, "~/" is the node's own, "/..." absolute). A launched graph's every publisher,
subscription, service and client must be allowed for its node's enclave, so a secured graph
(ROS_SECURITY_STRATEGY=Enforce) runs; and only the learner may publish the policy, reset the
plant and switch the controller's mode, only the monitor and the operator may ask for a
relearning session. The PyPI Fast DDS has no DDS Security, so enforcement itself is not run here.
"""

from __future__ import annotations

import signal
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from ros2_pilco.launcher import describe
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "security" / "ros2_pilco_policy.xml"
NODES = ("plant", "controller", "monitor", "learner")
LISTS = {"topics": ("topic", {"publish", "subscribe"}), "services": ("service", {"reply", "request"}),
         "actions": ("action", {"call", "execute"})}


def expand(name: str, ns: str, node: str) -> str:
    """A policy name as sros2's permissions template expands it."""
    ns = ns if ns.endswith("/") else ns + "/"
    if name.startswith("/"):
        return name
    if name.startswith("~"):
        return ns + node + name[1:]
    return ns + name


def load_policy() -> dict[str, dict[str, set[str]]]:
    """enclave path -> permission ("publish", "request", ...) -> fully qualified names allowed."""
    root = ET.parse(POLICY).getroot()
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    assert [c.tag for c in root] == ["enclaves"]
    allowed: dict[str, dict[str, set[str]]] = {}
    for enclave in root.find("enclaves"):
        assert enclave.tag == "enclave" and enclave.get("path", "").startswith("/"), enclave.attrib
        perms = allowed.setdefault(enclave.get("path"), {})
        for profiles in enclave:
            assert profiles.tag == "profiles"
            for profile in profiles:
                assert profile.tag == "profile" and profile.get("ns") and profile.get("node"), profile.attrib
                for rules in profile:
                    assert rules.tag in LISTS, f"{rules.tag} in a profile"
                    item, kinds = LISTS[rules.tag]
                    assert set(rules.attrib) <= kinds and rules.attrib, rules.attrib
                    assert set(rules.attrib.values()) == {"ALLOW"}, "the policy only allows (default: deny)"
                    names = [e.text.strip() for e in rules]
                    assert names and all(e.tag == item for e in rules), rules.tag
                    for kind in rules.attrib:
                        perms.setdefault(kind, set()).update(expand(n, profile.get("ns"), profile.get("node"))
                                                             for n in names)
    return allowed


def test_the_policy_has_an_enclave_for_each_node_as_the_launchers_name_them():
    allowed = load_policy()
    assert {d.enclave for d in describe()} | {f"{NS}/operator"} == set(allowed)


def test_only_the_learner_publishes_policies_resets_the_plant_and_switches_the_controller():
    allowed = load_policy()

    def who(kind: str, name: str) -> set[str]:
        return {e.rsplit("/", 1)[1] for e, perms in allowed.items() if name in perms.get(kind, set())}

    assert who("publish", f"{NS}/policy") == {"learner"}
    assert who("publish", f"{NS}/model") == {"learner"}
    assert who("publish", f"{NS}/effort_command") == {"controller"}
    assert who("publish", f"{NS}/joint_states") == {"plant"}
    assert who("publish", "/clock") == {"plant"}
    assert who("request", f"{NS}/plant/reset") == {"learner"}
    assert who("request", f"{NS}/controller/set_parameters") == {"learner", "operator"}
    assert who("request", f"{NS}/learner/retrain") == {"operator"}  # the monitor uses the action
    assert who("call", f"{NS}/learner/relearn") == {"monitor", "operator"}
    assert who("execute", f"{NS}/learner/relearn") == {"learner"}


def test_the_policy_allows_everything_the_launched_nodes_do(ros, tmp_path):
    launch = ros.start("launch", "ros2-pilco", "launch", "--data-dir", str(tmp_path / "data"),
                       "--param", "learner:auto_start=false")
    for n in NODES:
        ros.wait_for_node(n, timeout=60)
    node = ros.node

    def endpoints(n: str) -> dict[str, set[str]]:
        found = {"publish": node.get_publisher_names_and_types_by_node(n, NS),
                 "subscribe": node.get_subscriber_names_and_types_by_node(n, NS),
                 "reply": node.get_service_names_and_types_by_node(n, NS),
                 "request": node.get_client_names_and_types_by_node(n, NS)}
        return {kind: {name for name, _ in items} for kind, items in found.items()}

    # discovery reports a node's endpoints one by one: wait until all kinds have arrived (the
    # monitor's retrain client and the learner's reset and parameter clients exist from the start)
    def complete() -> bool:
        seen = {n: endpoints(n) for n in NODES}
        return all(seen[n][k] for n in NODES for k in ("publish", "subscribe", "reply")) and \
            len(seen["learner"]["request"]) >= 7 and seen["monitor"]["request"]
    wait_until(complete, 30, "every node's endpoints in the graph")
    time.sleep(1.0)  # and the stragglers
    allowed = load_policy()
    missing = {}
    for n in NODES:
        perms = allowed[f"{NS}/{n}"]
        for kind, names in endpoints(n).items():
            # an action's services and topics (<action>/_action/...) are allowed as the action
            action_kind = "execute" if kind in ("publish", "reply") else "call"
            gaps = sorted(name for name in names if name not in perms.get(kind, set())
                          and not ("/_action/" in name and name.split("/_action/")[0] in perms.get(action_kind, set())))
            if gaps:
                missing[f"{n} {kind}"] = gaps
    assert not missing, f"the policy denies what the nodes do: {missing}"
    assert launch.stop(signal.SIGINT, timeout=40) == 0, launch.output()[-4000:]
