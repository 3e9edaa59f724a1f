"""Attacks on a running mprd fleet from the stock Zenoh client (eclipse-zenoh), for the tests.

Usage: attack.py PLAN.json. The plan names the endpoint, the credentials (or none), and the
attacks with their payloads (hex, encoded by the Rust test with mprd's own wire format). Prints
one JSON object: what each attack observed (replies received, liveliness tokens seen, whether a
session could be opened at all).
"""
import json
import sys
import time

import zenoh


def config(plan, creds):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("client"))
    c.insert_json5("connect/endpoints", json.dumps([plan["endpoint"]]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    # A client gives up on its endpoint quickly instead of retrying for ever.
    c.insert_json5("connect/timeout_ms", "3000")
    c.insert_json5("connect/exit_on_failure", "true")
    if creds:
        tls = {
            "root_ca_certificate": creds["ca"],
            "connect_private_key": creds["key"],
            "connect_certificate": creds["cert"],
            "enable_mtls": True,
            "verify_name_on_connect": False,
        }
        c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


def open_session(plan, creds):
    try:
        return zenoh.open(config(plan, creds)), None
    except Exception as e:  # an unauthenticated peer is refused here
        return None, str(e)


def replies(session, key, payload, timeout):
    got = []
    kwargs = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = bytes.fromhex(payload)
    for r in session.get(key, **kwargs):
        if r.ok is not None:
            got.append(str(r.ok.key_expr))
        else:
            got.append("error")
    return got


def main():
    with open(sys.argv[1]) as f:
        plan = json.load(f)
    out = {}
    session, error = open_session(plan, plan.get("credentials"))
    out["opened"] = session is not None
    if error:
        out["open_error"] = error
    if session is None:
        print(json.dumps(out))
        return
    for attack in plan["attacks"]:
        kind, key = attack["kind"], attack.get("key")
        name = attack["name"]
        if kind == "get":
            out[name] = replies(session, key, attack.get("payload"), attack.get("timeout", 2.0))
        elif kind == "put":
            pub = session.declare_publisher(key)
            for payload in attack["payloads"]:
                pub.put(bytes.fromhex(payload))
                time.sleep(attack.get("interval", 0.01))
            out[name] = len(attack["payloads"])
        elif kind == "token":
            token = session.liveliness().declare_token(key)
            time.sleep(1.0)
            # What the fleet's liveliness shows now, asked through a second session.
            other, _ = open_session(plan, plan.get("credentials"))
            seen = []
            if other is not None:
                for r in other.liveliness().get(attack["query"], timeout=2.0):
                    if r.ok is not None:
                        seen.append(str(r.ok.key_expr))
                other.close()
            out[name] = seen
            token.undeclare()
        elif kind == "alive":
            out[name] = [str(r.ok.key_expr) for r in session.liveliness().get(attack["query"], timeout=2.0) if r.ok is not None]
        else:
            raise SystemExit(f"unknown attack kind {kind}")
    session.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
