"""Scenario files: shipped scenarios, round trip, overrides, and one-line errors."""

import dataclasses
import tomllib

import pytest

from skyfleet.config import (
    SECTIONS,
    Scenario,
    ScenarioError,
    field_docs,
    load_scenario,
    replace,
    scenario_from_dict,
    scenario_to_toml,
    shipped_scenarios,
)


def test_shipped_scenarios_match_the_paper():
    assert {"baseline", "high_load", "high_threat"} <= set(shipped_scenarios())
    base = load_scenario("baseline")
    assert base.n_uav == 20 and base.n_byzantine == 2 and base.tasks.arrival_rate == 0.5
    assert load_scenario("high_load").tasks.arrival_rate == 0.9
    assert load_scenario("high_threat").n_byzantine == 4


def test_simulation_parameters_table_is_in_the_baseline():
    b = load_scenario("baseline")
    f, c, t, tr, br, rw = b.flight, b.comms, b.tasks, b.trust, b.brain, b.reward
    assert (f.area_x_m, f.area_y_m) == (2000.0, 2000.0)
    assert (f.altitude_min_m, f.altitude_max_m) == (50.0, 100.0)
    assert b.sim.slots == 2000 and t.n_devices == 50 and b.adversary.byzantine_fraction == 0.1
    assert (c.los_a, c.los_b, c.bandwidth_hz, c.p_device_w) == (9.61, 0.16, 20e6, 0.1)
    assert (c.noise_dbm_per_hz, c.shadow_los_db, c.shadow_nlos_db, c.k_a2a_db) == (
        -174.0,
        4.0,
        12.0,
        20.0,
    )
    assert (t.data_min_bits, t.data_max_bits) == (0.5e6, 2.0e6)
    assert (t.density_min_cycles_per_bit, t.density_max_cycles_per_bit) == (500.0, 2500.0)
    assert (t.cpu_min_hz, t.cpu_max_hz) == (1e9, 2e9)
    assert (f.v_max_mps, f.d_min_m, round(f.p0_w, 1), round(f.pi_w, 1)) == (25.0, 50.0, 79.9, 88.6)
    assert (tr.block_interval_s, tr.tx_size_bytes, tr.msg_size_bytes, tr.r_min_bps) == (
        2.0,
        256,
        128,
        1e6,
    )
    assert (tr.e_validation_j, tr.p_th_shard, tr.beta_s, tr.beta_l, tr.fusion_lambda) == (
        0.002,
        0.8,
        0.3,
        0.05,
        0.4,
    )
    assert tr.checkpoint_blocks == 10
    assert br.hidden == (256, 256, 128) and (br.lr_actor, br.lr_critic) == (1e-4, 1e-3)
    assert (br.gamma, br.replay_size, br.batch_size) == (0.99, 1_000_000, 1024)
    assert (rw.w_d, rw.w_e, rw.w_r) == (0.4, 0.4, 0.2)


@pytest.mark.parametrize("name", shipped_scenarios())
def test_show_round_trips(name):
    sc = load_scenario(name)
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))) == sc


def test_every_field_has_a_unit_line():
    for cls in (*SECTIONS.values(), Scenario):
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in SECTIONS:
                continue
            assert docs.get(f.name), f"{cls.__name__}.{f.name} lacks a docstring line"


def test_overrides_and_replace():
    sc = load_scenario("baseline", ["tasks.arrival_rate=0.7", "n_uav=10"])
    assert sc.tasks.arrival_rate == 0.7 and sc.n_uav == 10
    assert replace(sc, **{"tasks.arrival_rate": 0.2}).tasks.arrival_rate == 0.2
    assert replace(sc, tasks__arrival_rate=0.3).tasks.arrival_rate == 0.3


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("tasks.bogus=1", "tasks.bogus = 1: expected a known key of [tasks]"),
        ("tasks.n_devices=1.5", "tasks.n_devices = 1.5: expected an integer"),
        ('tasks.arrival_rate="lots"', "tasks.arrival_rate = 'lots': expected a number"),
        ("trust.beta_s=1.5", "trust.beta_s = 1.5: expected a value in (0.0, 1.0]"),
        ("flight.setpoint_hz=3.0", "expected a period that divides sim.slot_s = 2.5"),
        (
            "tasks.deadline_max_s=1.0",
            "tasks.deadline_max_s = 1.0: expected a value >= deadline_min_s",
        ),
        ("bogus=1", "bogus = 1: expected a known top-level key"),
    ],
)
def test_bad_overrides_name_file_key_value_and_expectation(override, fragment):
    with pytest.raises(ScenarioError) as err:
        load_scenario("baseline", [override])
    line = str(err.value)
    assert "\n" not in line and line.startswith("baseline.toml (with --set): ")
    assert fragment in line


def test_bad_files(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match="nope.toml: file not found"):
        load_scenario(str(missing))
    bad = tmp_path / "bad.toml"
    bad.write_text("[tasks\narrival_rate = 0.5\n")
    with pytest.raises(ScenarioError, match="bad.toml: TOML syntax error"):
        load_scenario(str(bad))
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('extends = "baseline"\n[comms]\nneighbor_slots = 0\n')
    with pytest.raises(ScenarioError, match=r"wrong.toml: comms.neighbor_slots = 0: expected"):
        load_scenario(str(wrong))
    with pytest.raises(ScenarioError, match="--scenario = 'nosuch': expected a shipped scenario"):
        load_scenario("nosuch")


def test_user_file_extends_a_shipped_scenario(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('extends = "high_load"\nn_uav = 10\n[adversary]\nselfish_fraction = 0.1\n')
    sc = load_scenario(str(p))
    assert sc.name == "mine" and sc.n_uav == 10 and sc.tasks.arrival_rate == 0.9
    assert sc.n_selfish == 1


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["scenario", "show", "baseline", "--set", "tasks.bogus=1"], "tasks.bogus = 1"),
        (["run", "--set", "sim.slot_s=-1", "--slots", "3"], "sim.slot_s = -1.0"),
        (["run", "--scheme", "nosuch", "--slots", "3"], "--scheme = 'nosuch'"),
        (["run", "--slots", "0"], "--slots = '0': expected a positive integer"),
        (["run", "--slots", "ten"], "--slots = 'ten'"),
        (["run", "--scenario", "/nonexistent/x.toml"], "x.toml: file not found"),
        (["run", "--record", "out.txt", "--slots", "2"], "--record = 'out.txt'"),
        (
            ["run", "--scheme", "local", "--policy", "bundled", "--slots", "2"],
            "scheme 'local' does not take trained weights",
        ),
        (["run", "--no-chain", "--ledger", "x.db", "--slots", "2"], "--ledger needs the chain on"),
        (["scenario", "sweep", "nosuch"], "--scenario = 'sweep_nosuch'"),
    ],
)
def test_cli_bad_input_is_one_line(cli, args, fragment):
    r = cli(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert fragment in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_cli_show_loads_back(cli, tmp_path):
    r = cli("scenario", "show", "high_threat", "--set", "n_uav=15")
    assert r.returncode == 0, r.stderr
    p = tmp_path / "shown.toml"
    p.write_text(r.stdout)
    sc = load_scenario(str(p))
    assert sc == load_scenario("high_threat", ["n_uav=15"])


def test_sweeps_cover_the_paper_axes():
    from skyfleet.config import load_sweep, sweep_names

    assert set(sweep_names()) == {"n_uav", "arrival_rate", "density"}
    _, pts = load_sweep("n_uav")
    assert [v for v, _ in pts] == [5, 10, 15, 20, 25]
    assert [sc.n_byzantine for _, sc in pts] == [1, 1, 2, 2, 3]  # 10 %, rounded half up
    _, pts = load_sweep("arrival_rate")
    assert [sc.tasks.arrival_rate for _, sc in pts] == [0.1, 0.3, 0.5, 0.7, 0.9]
    _, pts = load_sweep("density")
    assert (
        pts[0][1].tasks.density_min_cycles_per_bit
        == pts[0][1].tasks.density_max_cycles_per_bit
        == 500
    )
    assert pts[-1][1].tasks.density_min_cycles_per_bit == 2500


def test_training_recipe_keeps_the_baseline_shape():
    """A policy trained on `train_baseline` must run on `baseline`: same fleet, same slots of
    neighbours, same tasks; only the chain engine, the episode length and [brain] differ."""
    base, train = load_scenario("baseline"), load_scenario("train_baseline")
    assert train.n_uav == base.n_uav and train.comms == base.comms and train.tasks == base.tasks
    assert train.adversary == base.adversary and train.reward == base.reward
    assert train.trust.engine == "closed_form" and train.sim.slots == 100
    assert train.brain.twin_critics and train.brain.team_reward == 1.0
    # live orbits about the stations (the baseline's trajectory), an actor without agent ids
    assert base.flight.trajectory == train.flight.trajectory == "orbit"
    assert not train.brain.hover and not train.brain.agent_id
