"""The router's access control, derived from the key table: default deny, one user per role.

Each role of `keys.ROLES` is a Zenoh user of the same name (usrpwd authentication) and may
do exactly what `keys.STREAMS` gives it, seen from the router:

- publish: put its messages (ingress) and learn who subscribes to them (declare_subscriber,
  egress: a client sends a put only where a subscriber is known);
- subscribe: declare its subscribers (ingress) and receive those messages (put, egress);
- hold its own liveliness token (ingress) and watch the tokens it subscribes to
  (declare_liveliness_subscriber and liveliness_query in, liveliness_token and reply out).

Everything else is denied, silently (a denied put is simply not delivered): the `monitor`
role may only listen; only servo_comm may command the controllers; nobody but kinematics
sends joint set-points.
"""

from __future__ import annotations

from typing import Any

from . import keys


def _is_token(deployment: str, expr: str) -> bool:
    """Whether a key expression of keys.publications/subscriptions is a liveliness token's."""
    parts = expr.removeprefix(keys.prefix(deployment) + "/").split("/")
    for s in keys.STREAMS:
        template = s.key.split("/")
        if s.schema is None and len(template) == len(parts) and all(
                t.startswith("{") or t == p for t, p in zip(template, parts, strict=True)):
            return True
    return False


def _split(deployment: str, exprs: tuple[str, ...]) -> tuple[list[str], list[str]]:
    """(message key expressions, liveliness token key expressions)."""
    tokens = [e for e in exprs if _is_token(deployment, e)]
    return [e for e in exprs if e not in tokens], tokens


def _rule(rule_id: str, flow: str, messages: list[str], exprs: list[str]
          ) -> dict[str, Any] | None:
    if not exprs:
        return None
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": sorted(set(exprs))}


def access_control(deployment: str) -> dict[str, Any]:
    """zenoh's `access_control` configuration for one deployment."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in keys.ROLES:
        publish, own_token = _split(deployment, keys.publications(deployment, role))
        subscribe, watch = _split(deployment, keys.subscriptions(deployment, role))
        # subscribers declare the stream's wildcard (ops/reply/*), which a role's own key
        # (ops/reply/kinematics) does not include: the publisher must learn of those too
        learn = publish + [keys.wildcard(deployment, s) for s in keys.STREAMS
                           if s.schema is not None and keys.key_of_role(s, role)]
        mine = [r for r in (
            _rule(f"{role}: publish", "ingress", ["put", "delete"], publish),
            _rule(f"{role}: publish, learn subscribers", "egress", ["declare_subscriber"],
                  learn),
            _rule(f"{role}: subscribe", "ingress", ["declare_subscriber"], subscribe),
            _rule(f"{role}: receive", "egress", ["put", "delete"], subscribe),
            _rule(f"{role}: token", "ingress", ["liveliness_token"], own_token),
            _rule(f"{role}: watch", "ingress", ["declare_liveliness_subscriber",
                                                "liveliness_query"], watch),
            _rule(f"{role}: see tokens", "egress", ["liveliness_token", "reply"], watch),
        ) if r is not None]
        rules += mine
        subjects.append({"id": role, "usernames": [role]})
        policies.append({"id": role, "rules": [r["id"] for r in mine], "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
