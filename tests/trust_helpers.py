"""Shared pieces of the trust-layer tests."""

from __future__ import annotations

from skyfleet.trust.audit import CommittedParams

P = CommittedParams(1.5e9, 0.1)
"""The continuous parameters every test offload commits to."""
SALT = bytes(16)


def offload(layer, slot, req, prov, task, ok=True):
    """One offloaded task through `layer`: the provider's commitment, then the requester's
    record with feedback `ok` (success, deadline met and hash matched alike)."""
    layer.commit_offload(slot, req, prov, task, 1.0, P, SALT)
    layer.record_offload(
        slot,
        req,
        prov,
        task,
        1.0,
        result_hash=b"\x01" * 32,
        success=ok,
        deadline_met=ok,
        hash_ok=ok,
        params=P,
        salt=SALT,
        cycles=1.5e9,
        t_compute_s=1.0,
    )
