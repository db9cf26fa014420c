"""The SIL swarm: one agent per aircraft — its actor, offload protocol, trust replica and ledger —
flying a MAVLink vehicle and talking to the others over the signed skyfleet dialect."""
