"""Checks of the API contract that Schemathesis loads (``SCHEMATHESIS_HOOKS=schemathesis_hooks``).

- ``robot_rules_only``: a schema-valid request is refused with 422 only for a rule the JSON schema
  cannot state, one of ``server.api_schema.ROBOT_RULES`` (listed in the OpenAPI description);
  any other 422 of a schema-valid request means the schema is too loose.
- ``no_server_fault``: never a 500; a 503 only as the error envelope of kind ``unavailable``.
"""

from __future__ import annotations

import schemathesis

from seiko_teleop.server.api_schema import ROBOT_RULES


def _error(response) -> dict:
    try:
        return response.json().get("error") or {}
    except Exception:  # noqa: BLE001 - not JSON: no envelope
        return {}


@schemathesis.check
def robot_rules_only(ctx, response, case):
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code != 422:
        return None
    err = _error(response)
    if err.get("field") not in ROBOT_RULES:
        raise AssertionError(f"a schema-valid request refused outside the documented robot rules: {err}")
    return None


@schemathesis.check
def no_server_fault(ctx, response, case):
    if response.status_code == 503 and _error(response).get("kind") == "unavailable":
        return None
    if response.status_code >= 500:
        raise AssertionError(f"server fault {response.status_code}: {response.text[:300]}")
    return None
