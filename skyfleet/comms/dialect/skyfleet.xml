<?xml version="1.0"?>
<!--
  The skyfleet dialect: what aircraft tell each other about offloading and the trust chain.

  Message ids 44000-44099 are skyfleet's. That range lies between the highest id of
  icarous (42001) and the lowest of uAvionix (50001) and holds no message of any dialect
  pymavlink ships (a test checks every one). Node n (0-based) is MAVLink system n + 1.
  Large objects (a proposed batch, a prepared certificate, a new-view body, a block, a
  state snapshot, a long transaction) travel as SKY_CHUNK frames of one object id and are
  reassembled by the receiver in a bounded buffer; the header message names the object.
  Positions are local ENU metres from the scenario's origin; times are simulation time.
  The ground gateway (the ground devices' uplink) is node 253, MAVLink system 254.
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>44</dialect>
  <enums>
    <enum name="SKY_ROLE">
      <description>What a node does in its shard this round.</description>
      <entry value="0" name="SKY_ROLE_MEMBER"><description>Replica of its shard.</description></entry>
      <entry value="1" name="SKY_ROLE_PRIMARY"><description>Primary of its shard in the current view.</description></entry>
      <entry value="2" name="SKY_ROLE_OUTSIDE"><description>Not a consortium member (no vote).</description></entry>
    </enum>
    <enum name="SKY_DECLINE">
      <description>Why a provider declines an offload request.</description>
      <entry value="1" name="SKY_DECLINE_QUEUE"><description>Its queue would not finish the task before the deadline.</description></entry>
      <entry value="2" name="SKY_DECLINE_UNKNOWN_REQUESTER"><description>The requester is not an admitted identity.</description></entry>
      <entry value="3" name="SKY_DECLINE_NOT_PROVIDER"><description>The request names another provider.</description></entry>
    </enum>
    <enum name="SKY_OUTCOME">
      <description>What the requester saw of an offloaded task (its feedback).</description>
      <entry value="0" name="SKY_OUTCOME_ON_TIME"><description>Correct result before the deadline.</description></entry>
      <entry value="1" name="SKY_OUTCOME_LATE"><description>Correct result after the deadline.</description></entry>
      <entry value="2" name="SKY_OUTCOME_WRONG"><description>A result whose hash does not match the recomputed one.</description></entry>
      <entry value="3" name="SKY_OUTCOME_NONE"><description>No result at all.</description></entry>
    </enum>
    <enum name="SKY_VOTE">
      <description>Phase of an SS-PBFT vote.</description>
      <entry value="1" name="SKY_VOTE_PREPARE"><description>PREPARE.</description></entry>
      <entry value="2" name="SKY_VOTE_COMMIT"><description>COMMIT.</description></entry>
      <entry value="3" name="SKY_VOTE_ORDER"><description>ORDER: a member signs its block's height, previous hash and hash (the order certificate).</description></entry>
    </enum>
    <enum name="SKY_OBJECT">
      <description>What a chunked object holds.</description>
      <entry value="1" name="SKY_OBJECT_BATCH"><description>A proposed batch of transactions (pre-prepare).</description></entry>
      <entry value="2" name="SKY_OBJECT_CERT"><description>A prepared certificate (view change).</description></entry>
      <entry value="3" name="SKY_OBJECT_NEW_VIEW"><description>A new-view body: view changes and the batch.</description></entry>
      <entry value="4" name="SKY_OBJECT_DECIDED"><description>A decision: quorum certificate and batch.</description></entry>
      <entry value="5" name="SKY_OBJECT_BLOCK"><description>A ledger block (block sync).</description></entry>
      <entry value="6" name="SKY_OBJECT_STATE"><description>A state snapshot (state sync).</description></entry>
      <entry value="7" name="SKY_OBJECT_TX"><description>A signed transaction too long for SKY_TX.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="44000" name="SKY_BEACON">
      <description>A node's state for its neighbours' tables, sent every slot.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time.</field>
      <field type="uint16_t" name="node">Sender's node id.</field>
      <field type="float" name="x" units="m">East of the origin.</field>
      <field type="float" name="y" units="m">North of the origin.</field>
      <field type="float" name="z" units="m">Altitude above the origin.</field>
      <field type="float" name="vx" units="m/s">East velocity.</field>
      <field type="float" name="vy" units="m/s">North velocity.</field>
      <field type="float" name="vz" units="m/s">Up velocity.</field>
      <field type="float" name="backlog" units="s">Time until its compute queue is empty.</field>
      <field type="float" name="cpu_max" units="Hz">Its CPU frequency, f_max.</field>
      <field type="float" name="f_alloc" units="Hz">CPU frequency it allocates to tasks it accepts.</field>
      <field type="uint16_t" name="shard">Its shard this round.</field>
      <field type="uint8_t" name="role" enum="SKY_ROLE">Its role this round.</field>
      <field type="uint32_t" name="height">Height of its ledger head.</field>
    </message>
    <message id="44001" name="SKY_OFFLOAD_REQUEST">
      <description>A requester asks a provider to compute a task (sent when the task's input has been transmitted).</description>
      <field type="uint64_t" name="slot_start_usec" units="us">Start of the slot the task was released in.</field>
      <field type="uint32_t" name="task">Task id (unique per requester).</field>
      <field type="uint16_t" name="requester">Requester's node id.</field>
      <field type="uint16_t" name="provider">Provider's node id.</field>
      <field type="uint32_t" name="data_bits" units="bit">Input size.</field>
      <field type="uint64_t" name="cycles">CPU cycles the task needs.</field>
      <field type="float" name="deadline" units="s">Maximum tolerable latency from the slot start, T^max.</field>
    </message>
    <message id="44002" name="SKY_OFFLOAD_ACCEPT">
      <description>The provider queues the task.</description>
      <field type="uint32_t" name="task">Task id.</field>
      <field type="uint16_t" name="requester">Requester's node id.</field>
      <field type="uint16_t" name="provider">Provider's node id.</field>
      <field type="double" name="finish" units="s">Simulation time at which the result is expected.</field>
      <extensions/>
      <field type="double" name="f_commit" units="Hz">CPU frequency the provider commits to (its CommitmentTx's opening).</field>
      <field type="double" name="p_tx" units="W">The provider's transmit power at the commitment (its CommitmentTx's opening).</field>
    </message>
    <message id="44003" name="SKY_OFFLOAD_DECLINE">
      <description>The provider does not take the task.</description>
      <field type="uint32_t" name="task">Task id.</field>
      <field type="uint16_t" name="requester">Requester's node id.</field>
      <field type="uint16_t" name="provider">Provider's node id.</field>
      <field type="uint8_t" name="reason" enum="SKY_DECLINE">Why.</field>
    </message>
    <message id="44004" name="SKY_OFFLOAD_RESULT">
      <description>The provider's result of a task, by its hash.</description>
      <field type="uint32_t" name="task">Task id.</field>
      <field type="uint16_t" name="requester">Requester's node id.</field>
      <field type="uint16_t" name="provider">Provider's node id.</field>
      <field type="uint8_t[32]" name="result_hash">SHA-256 of the result.</field>
      <field type="float" name="t_compute" units="s">Service time the provider reports (start of its run to the result).</field>
    </message>
    <message id="44005" name="SKY_OFFLOAD_FEEDBACK">
      <description>The requester's verdict on a task; the signed record follows as SKY_TX.</description>
      <field type="uint32_t" name="task">Task id.</field>
      <field type="uint16_t" name="requester">Requester's node id.</field>
      <field type="uint16_t" name="provider">Provider's node id.</field>
      <field type="uint8_t" name="outcome" enum="SKY_OUTCOME">What it saw.</field>
      <field type="float" name="delay" units="s">Delay from release to result.</field>
      <field type="uint8_t[32]" name="tx_digest">Digest of the signed record transaction.</field>
    </message>
    <message id="44006" name="SKY_COMMITMENT">
      <description>A node's commitment to the parameters it will serve with (audited later).</description>
      <field type="uint32_t" name="round">Round the commitment is for.</field>
      <field type="uint16_t" name="node">Committing node id.</field>
      <field type="uint8_t[32]" name="commitment">Hash commitment to its parameters.</field>
      <field type="uint8_t[32]" name="tx_digest">Digest of the signed commitment transaction.</field>
    </message>
    <message id="44007" name="SKY_TX">
      <description>One signed transaction for the mempool, in its canonical encoding.</description>
      <field type="uint16_t" name="sender">Node that relays it.</field>
      <field type="uint8_t" name="len">Bytes used in data.</field>
      <field type="uint8_t[240]" name="data">The encoded transaction.</field>
    </message>
    <message id="44008" name="SKY_TASK">
      <description>A ground device's task, uploaded to the aircraft it is associated with (sent by the ground gateway when the upload completes).</description>
      <field type="uint64_t" name="slot_start_usec" units="us">Start of the slot the task was released in.</field>
      <field type="uint32_t" name="task">Task id (unique per aircraft).</field>
      <field type="uint16_t" name="device">Ground device that generated it.</field>
      <field type="uint16_t" name="aircraft">Node id of the aircraft it is uploaded to.</field>
      <field type="uint32_t" name="data_bits" units="bit">Input size.</field>
      <field type="uint64_t" name="cycles">CPU cycles the task needs.</field>
      <field type="float" name="deadline" units="s">Maximum tolerable latency from the slot start, T^max.</field>
    </message>
    <message id="44010" name="SKY_PBFT_PREPREPARE">
      <description>The primary proposes a batch; the batch follows as a SKY_OBJECT_BATCH object.</description>
      <field type="uint32_t" name="round">Consensus round.</field>
      <field type="uint16_t" name="shard">Shard.</field>
      <field type="uint32_t" name="view">View.</field>
      <field type="uint16_t" name="sender">Primary's node id.</field>
      <field type="uint8_t[32]" name="digest">Batch digest.</field>
      <field type="uint8_t[64]" name="sig">Primary's PREPARE vote on the digest.</field>
      <field type="uint32_t" name="object">Object id of the batch.</field>
      <field type="uint32_t" name="object_len" units="bytes">Length of the batch object.</field>
    </message>
    <message id="44011" name="SKY_PBFT_VOTE">
      <description>A PREPARE or COMMIT vote.</description>
      <field type="uint8_t" name="phase" enum="SKY_VOTE">Phase.</field>
      <field type="uint32_t" name="round">Consensus round.</field>
      <field type="uint16_t" name="shard">Shard.</field>
      <field type="uint32_t" name="view">View.</field>
      <field type="uint16_t" name="sender">Voter's node id.</field>
      <field type="uint8_t[32]" name="digest">Batch digest.</field>
      <field type="uint8_t[64]" name="sig">Voter's signature.</field>
    </message>
    <message id="44012" name="SKY_PBFT_VIEW_CHANGE">
      <description>A replica asks for a new view; its prepared certificate, if any, follows as a SKY_OBJECT_CERT object.</description>
      <field type="uint32_t" name="round">Consensus round.</field>
      <field type="uint16_t" name="shard">Shard.</field>
      <field type="uint32_t" name="new_view">View asked for.</field>
      <field type="uint16_t" name="sender">Replica's node id.</field>
      <field type="uint8_t[64]" name="sig">Replica's signature.</field>
      <field type="uint32_t" name="object">Object id of the certificate (0: none).</field>
      <field type="uint32_t" name="object_len" units="bytes">Length of the certificate object.</field>
    </message>
    <message id="44013" name="SKY_PBFT_NEW_VIEW">
      <description>The new primary starts a view; the view changes and the batch follow as a SKY_OBJECT_NEW_VIEW object.</description>
      <field type="uint32_t" name="round">Consensus round.</field>
      <field type="uint16_t" name="shard">Shard.</field>
      <field type="uint32_t" name="view">New view.</field>
      <field type="uint16_t" name="sender">New primary's node id.</field>
      <field type="uint8_t[64]" name="sig">New primary's signature on the new view.</field>
      <field type="uint8_t[64]" name="psig">New primary's PREPARE vote on the batch.</field>
      <field type="uint32_t" name="object">Object id of the body.</field>
      <field type="uint32_t" name="object_len" units="bytes">Length of the body object.</field>
    </message>
    <message id="44014" name="SKY_PBFT_CHECKPOINT">
      <description>A member's signature on the state at a checkpoint height: it signs (height, the block hash at that height, the contract state digest after it); the receiver knows the block hash.</description>
      <field type="uint32_t" name="height">Checkpoint height.</field>
      <field type="uint16_t" name="sender">Member's node id.</field>
      <field type="uint8_t[32]" name="digest">Contract state digest after that height's block.</field>
      <field type="uint8_t[64]" name="sig">Member's signature.</field>
    </message>
    <message id="44015" name="SKY_PBFT_DECIDED">
      <description>A decided batch for the replicas that missed the commit; quorum certificate and batch follow as a SKY_OBJECT_DECIDED object.</description>
      <field type="uint32_t" name="round">Consensus round.</field>
      <field type="uint16_t" name="shard">Shard.</field>
      <field type="uint32_t" name="view">View it was decided in.</field>
      <field type="uint16_t" name="sender">Sender's node id.</field>
      <field type="uint8_t[32]" name="digest">Batch digest.</field>
      <field type="uint32_t" name="object">Object id of the body.</field>
      <field type="uint32_t" name="object_len" units="bytes">Length of the body object.</field>
    </message>
    <message id="44020" name="SKY_CHUNK">
      <description>One fragment of a large object.</description>
      <field type="uint32_t" name="object">Object id (unique per sender).</field>
      <field type="uint16_t" name="sender">Sender's node id.</field>
      <field type="uint8_t" name="kind" enum="SKY_OBJECT">What the object holds.</field>
      <field type="uint16_t" name="index">Fragment index, 0-based.</field>
      <field type="uint16_t" name="count">Number of fragments.</field>
      <field type="uint32_t" name="total_len" units="bytes">Length of the whole object.</field>
      <field type="uint8_t" name="len">Bytes used in data.</field>
      <field type="uint8_t[232]" name="data">The fragment.</field>
    </message>
    <message id="44021" name="SKY_SYNC_REQUEST">
      <description>A node that fell behind asks for blocks (or a state snapshot).</description>
      <field type="uint16_t" name="sender">Asking node id.</field>
      <field type="uint16_t" name="target">Node asked.</field>
      <field type="uint32_t" name="from_height">First height wanted.</field>
      <field type="uint32_t" name="to_height">Last height wanted.</field>
      <field type="uint8_t" name="kind" enum="SKY_OBJECT">SKY_OBJECT_BLOCK or SKY_OBJECT_STATE.</field>
    </message>
    <message id="44022" name="SKY_SYNC_BLOCK">
      <description>One block of a sync answer; the block follows as a SKY_OBJECT_BLOCK object.</description>
      <field type="uint16_t" name="sender">Answering node id.</field>
      <field type="uint16_t" name="target">Node that asked.</field>
      <field type="uint32_t" name="height">Block height.</field>
      <field type="uint8_t[32]" name="block_hash">Block hash.</field>
      <field type="uint32_t" name="object">Object id of the block.</field>
      <field type="uint32_t" name="object_len" units="bytes">Length of the block object.</field>
    </message>
    <message id="44030" name="SKY_REPUTATION">
      <description>One page of a node's view of the on-chain reputations.</description>
      <field type="uint16_t" name="sender">Sender's node id.</field>
      <field type="uint32_t" name="height">Ledger height the scores are read at.</field>
      <field type="uint16_t" name="first">Node id of score[0].</field>
      <field type="uint8_t" name="count">Scores used.</field>
      <field type="float[32]" name="score">Reputations of nodes first .. first + count - 1.</field>
    </message>
  </messages>
</mavlink>
