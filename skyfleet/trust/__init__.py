"""Trust layer: consortium identities, signed transactions, the SQLite ledger, SS-PBFT
(sans-IO, sharded), the reputation contract and the commitment audit. See docs/trust.md.

Entry point for the simulator: `skyfleet.trust.chain.TrustLayer`. Nothing here imports
torch, PettingZoo, gymnasium or rerun.
"""
