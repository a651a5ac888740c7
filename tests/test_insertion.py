"""The insertion task (tacsim.tasks.insertion): the pin-board contact alone, then the Panda environment."""
import json

import numpy as np
import pytest

from tacsim.errors import UserError
from tacsim.tasks.insertion import (BOARD_FRICTION, PARTS, PIN_LENGTH_MM, SEATED_MM, Contact, InsertionEnv,
                                    PinBoardContact, expert_action)

K = 1.5   # N/mm, the spring between the commanded hand and the part


def _board(part="usb", clearance=0.4):
    return PinBoardContact(PARTS[part], (0.0, 0.0), 0.0, clearance)


def _free_at(board, e_mm, tip_mm):
    """The part origin with its pins' lateral error e and tips tip_mm above the board."""
    return np.array([e_mm[0], e_mm[1], tip_mm - board.part.tip_z_mm])


def test_misaligned_pins_rest_on_the_board_and_stick_under_a_push():
    b = _board()
    above = Contact(_free_at(b, (0.5, 0.0), 1.0), np.zeros(3), 0.0, "free")
    c = b.solve(_free_at(b, (0.5, 0.0), -2.0), above, K)         # 2 mm past the board top
    assert c.state == "blocked" and c.depth_mm == 0.0
    assert b.tip_height(c.position_mm[2]) == pytest.approx(0.0)
    assert c.force_N[2] == pytest.approx(2.0 * K)                  # the spring's push, nothing more
    # a lateral pull under the friction limit does not move the part; beyond it, it slides
    small = b.solve(_free_at(b, (0.5 + 0.9 * BOARD_FRICTION * 2.0, 0.0), -2.0), c, K)
    assert small.position_mm[0] == pytest.approx(0.5) and small.state == "blocked"
    big = b.solve(_free_at(b, (3.0, 0.0), -2.0), c, K)
    assert big.position_mm[0] == pytest.approx(3.0 - BOARD_FRICTION * 2.0)


def test_aligned_pins_slide_in_against_their_friction_and_seat():
    b = _board()
    friction = PARTS["usb"].friction_N
    above = Contact(_free_at(b, (0.1, 0.0), 1.0), np.zeros(3), 0.0, "free")
    # a push weaker than the pins' friction leaves them at the board top
    weak = b.solve(_free_at(b, (0.1, 0.0), -0.5 * friction / K), above, K)
    assert weak.state == "inserted" and weak.depth_mm < 1e-6
    # a stronger one moves them in until the spring balances the friction
    strong = b.solve(_free_at(b, (0.1, 0.0), -2.0 - friction / K), weak, K)
    assert strong.depth_mm == pytest.approx(2.0) and strong.force_N[2] == pytest.approx(friction)
    seated = b.solve(_free_at(b, (0.1, 0.0), -10.0), strong, K)
    assert seated.state == "seated" and seated.depth_mm == pytest.approx(PIN_LENGTH_MM)
    # in the holes the walls stop a lateral move at the clearance, and their normal force adds friction
    wall = b.solve(_free_at(b, (1.2, 0.0), -2.5 - friction / K), strong, K)
    assert wall.position_mm[0] == pytest.approx(0.2)
    assert wall.force_N[0] == pytest.approx(K * (0.2 - 1.2))
    assert wall.depth_mm < strong.depth_mm + 0.5                    # the wall's friction held it back


def test_zero_clearance_never_lets_a_pin_in():
    b = _board(clearance=0.0)
    c = Contact(_free_at(b, (1e-4, 0.0), 1.0), np.zeros(3), 0.0, "free")
    for _ in range(5):
        c = b.solve(_free_at(b, (1e-4, 0.0), -3.0), c, K)
    assert c.state == "blocked" and c.depth_mm == 0.0


@pytest.fixture(scope="module")
def env():
    e = InsertionEnv("toggle", camera_px=32, seed=3)
    yield e
    e.close()


def test_the_expert_seats_every_part_on_a_fixed_seed():
    for name in PARTS:
        with InsertionEnv(name, camera_px=0, tactile=False, seed=0) as e:
            for episode in range(2):
                e.reset(episode)
                done = False
                while not done:
                    _, done, info = e.step(expert_action(e))
                assert info["success"], (name, episode, info)
                assert info["depth_mm"] >= SEATED_MM and info["step"] <= 15


def test_zero_clearance_jams_the_expert_and_loads_the_grasp():
    with InsertionEnv("toggle", clearance_mm=0.0, camera_px=0, tactile=False) as e:
        e.reset(0)
        infos = []
        done = False
        while not done:   # centred on the holes by the expert, and always pushing down
            _, done, info = e.step(expert_action(e)[:2].tolist() + [-1.0])
            infos.append(info)
    assert not infos[-1]["success"] and max(i["depth_mm"] for i in infos) == 0.0
    # pushing on a jam loads the grasp until the part slips in the hand (and at last slides out of it)
    assert infos[-1]["slipped_mm"] > 1.0 and (infos[-1]["lost"] or infos[-1]["step"] == 30)
    assert any(i["contact"] == "blocked" and i["force_N"][2] > 0.5 for i in infos)


# A cloned policy's pushes in test episode 25 (seed 1000) on toggle: the jam slips the part ~13.5 mm up in the hand,
# until the pads' sliver left on the gels cannot carry the grip (the press would pass through the gel). That
# grasp is lost, and it is the same episode whether the frames are rendered or not.
SLIP_OUT_ACTIONS = [[-0.26, -0.46, -0.96], [-0.24, 0.05, -0.96], [0.07, 0.06, -0.88]] + [[0.0, 0.05, -0.98]] * 17


def test_a_grasp_slipped_to_a_sliver_of_the_pads_is_lost_with_or_without_frames():
    ends = []
    for tactile in (False, True):
        with InsertionEnv("toggle", camera_px=0, tactile=tactile, seed=1000) as e:
            e.reset(25)
            for a in SLIP_OUT_ACTIONS:
                obs, done, info = e.step(a)
                if done:
                    break
            ends.append((info["lost"], info["step"], info["slipped_mm"]))
    assert ends[0] == ends[1] and ends[0][0] and ends[0][2] > 10.0


def _shift_px(a, b, axis):
    """How many pixels frame b's print lies beyond frame a's along an image axis (0: rows, 1: columns): the
    lag that best aligns their profiles of the change from the no-contact frame."""
    pa, pb = (np.abs(x).mean(axis=(1 - axis, 2)) for x in (a, b))
    pa, pb = pa - pa.mean(), pb - pb.mean()
    lags = np.arange(-40, 41)
    return int(lags[np.argmax([np.dot(pa, np.roll(pb, -k)) for k in lags])])


def test_tactile_frames_follow_the_in_hand_pose_and_the_load(env):
    """The grip pad's print on the left gel moves by the in-hand offset, and by the gels' deflection under a
    jam's load (mm / the camera's mm per pixel)."""
    env.reset(0)
    bg = env.sensor.render(None, noise=False).astype(float)
    env.state.offset_mm[:] = 0.0
    base = env._observe()["tactile"]["left"] - bg
    env.state.offset_mm[0] = 1.0                 # 1 mm along the part
    moved = env._observe()["tactile"]["left"] - bg
    mm_per_px = env.sensor.spec["camera"]["view_width_mm"] / env.sensor.image_size[1]
    assert abs(abs(_shift_px(base, moved, 1)) * mm_per_px - 1.0) < 0.15
    # the board pushing the part up by 3 N drags the print along the gel by 3 N / (2 k) (towards the palm)
    env.state.offset_mm[0] = 0.0
    env.state.contact.force_N[:] = (0.0, 0.0, 3.0)
    loaded = env._observe()["tactile"]["left"] - bg
    assert abs(_shift_px(base, loaded, 0) * mm_per_px - 3.0 / (2 * env.k_gel)) < 0.15


def test_bad_arguments_are_one_line_errors(env):
    with pytest.raises(UserError, match="part 'dsub'"):
        InsertionEnv("dsub")
    env.reset(1)
    with pytest.raises(UserError, match="action"):
        env.step([0.0, 1.0])
    with pytest.raises(UserError, match="clearance_mm"):
        PinBoardContact(PARTS["toggle"], (0, 0), 0.0, -0.1)



@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two expert episodes recorded by a run stopped after the first and resumed: (args, paths, episodes run)."""
    from tacsim.tasks import demos

    args = dict(part="toggle", out=tmp_path_factory.mktemp("demos"), episodes=2, seed=1, camera_px=32)
    real, ran = demos.episode_samples, []

    def dies_at_episode_1(env, episode, *rest):
        ran.append(episode)
        if ran == [0, 1]:
            raise KeyboardInterrupt
        return real(env, episode, *rest)

    demos.episode_samples = dies_at_episode_1
    try:
        with pytest.raises(KeyboardInterrupt):
            demos.record(**args)
        paths = demos.record(**args)
    finally:
        demos.episode_samples = real
    return args, paths, ran


def test_demonstrations_are_fota_datasets_that_resume(recorded):
    from tacsim.dataset.check import check_path
    from tacsim.dataset.shards import iter_samples, list_shards
    from tacsim.tasks import demos

    args, paths, ran = recorded
    assert ran == [0, 1, 1]                         # resumed: episode 0 was not run again
    report = check_path(args["out"], progress=False)
    assert report["ok"], report
    keys = {}
    for m, path in paths.items():
        samples = [s for split in ("train", "val") for sh in list_shards(path / split) for s in iter_samples(sh)]
        keys[m] = sorted(k for k, _ in samples)
        labels = [json.loads(mem["json"]) for _, mem in samples]
        assert {lab["episode"] for lab in labels} == {0, 1} and all(lab["success"] for lab in labels)
    assert keys["left"] == keys["right"] == keys["camera"]
    assert demos.record(**args) == paths            # finished: nothing to do


def test_a_misjudging_expert_jams_and_its_labels_show_the_recovery():
    """Demonstrations with a pose error: the executed expert misses the holes and jams; the labels are the true
    expert's (lift and re-centre on the jam), and the episode still ends seated."""
    from tacsim.tasks import demos

    with InsertionEnv("toggle", camera_px=16, seed=1) as env:
        clean = [lab for *_, lab in demos.episode_samples(env, 1, 1)["left"]]
        noisy = [lab for *_, lab in demos.episode_samples(env, 1, 1, pose_error_mm=1.0)["left"]]
    assert "blocked" not in {lab["contact"] for lab in clean}
    jams = [lab for lab in noisy if lab["contact"] == "blocked"]
    assert jams and all(lab["action_z_mm"] > 0 for lab in jams) and noisy[0]["success"]


def test_a_cloned_policy_reloads_and_acts_deterministically(recorded, tmp_path):
    from tacsim.tasks.evaluate import evaluate
    from tacsim.tasks.policy import act, load_policy, train_policy

    args = recorded[0]
    out = train_policy("scratch", args["out"], "toggle", tmp_path / "policy", steps=3, batch_size=4, img_size=32)
    with InsertionEnv("toggle", camera_px=32, seed=5) as e:
        obs = e.reset(0)
    actions = []
    for _ in range(2):
        policy, inputs, record = load_policy(out)
        actions.append(act(policy, inputs, obs))
    assert record["arm"] == "scratch" and record["demos"] > 0
    assert np.array_equal(actions[0], actions[1]) and np.all(np.abs(actions[0]) <= 1.0)
    res = evaluate("toggle", episodes=1, seed=7, policy_dir=out, max_steps=3, progress=False)
    assert res["episodes"] == 1 and 0.0 <= res["success"] <= 1.0
    with pytest.raises(UserError, match="not a policy folder"):
        load_policy(args["out"])


def test_cloning_and_evaluating_in_a_worker_equal_doing_it_in_process(recorded, tmp_path):
    """`tacsim insertion` clones and evaluates in worker processes: the policy's weights and every episode's
    outcome must be those of the same job run in this process, so the published tables stand."""
    import multiprocessing as mp

    import torch

    from tacsim.tasks.evaluate import evaluate
    from tacsim.tasks.experiment import JOB_THREADS, _clone, _evaluate_into, _init_job_worker

    demo_root = recorded[0]["out"]
    torch.set_num_threads(JOB_THREADS)
    here_dir = _clone("scratch", demo_root, "toggle", tmp_path / "here", 3, 4, None)
    here = evaluate("toggle", episodes=2, seed=7, policy_dir=here_dir, max_steps=6, progress=False)
    with mp.get_context("forkserver").Pool(1, _init_job_worker) as pool:
        there_dir = pool.apply(_clone, ("scratch", demo_root, "toggle", tmp_path / "there", 3, 4, None))
        there = pool.apply(_evaluate_into, (tmp_path / "eval.json", "toggle", 2, 7, there_dir, 6))
    assert (here_dir / "policy.pt").read_bytes() == (there_dir / "policy.pt").read_bytes()
    assert there == here == json.loads((tmp_path / "eval.json").read_text())
    assert any(e["force_N"] > 0 for e in here["per_episode"])   # a float every action shaped, equal to the bit


def test_the_insertion_command_refuses_bad_input_in_one_line(tmp_path, capsys):
    from tacsim.cli import main

    assert main(["insertion", "--out", str(tmp_path), "--workers", "0"]) == 2
    assert main(["insertion", "--out", str(tmp_path), "--checkpoint", str(tmp_path / "nothing")]) == 2
    assert main(["insertion", "--out", str(tmp_path), "--arms", "t3", "--checkpoint", "none"]) == 2
    assert main(["insertion", "--out", str(tmp_path), "--checkpoint", "none", "--seeds", "1", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and "--workers 0" in err[0] and "no such checkpoint" in err[1]
    assert "--arms t3 needs --checkpoint" in err[2] and "--seeds 1 1: distinct" in err[3]
    assert not any(tmp_path.iterdir())                  # nothing written


def test_a_new_checkpoint_clones_the_t3_arm_again_and_only_then(tmp_path):
    """`tacsim insertion --arms t3` after `make pretrain` made a new checkpoint at the same path: the cached t3
    policy (and its evaluation) from the old weights must not be reused; with the same weights it is."""
    import torch

    from tacsim.t3.checkpoint import save_checkpoint, weights_digest
    from tacsim.t3.model import build_t3
    from tacsim.tasks.experiment import run_all

    ck = tmp_path / "ck"
    policy_json = tmp_path / "out" / "policies" / "toggle_t3" / "policy.json"
    digests = []
    for seed in (0, 1, 1):
        if len(digests) < 2:
            torch.manual_seed(seed)
            save_checkpoint(ck, build_t3("tiny", {"wedge": "wedge"}, {}, img_size=32), {})
        run_all(tmp_path / "out", str(ck), "quick", parts=("toggle",), workers=1, arms=("t3",))
        record = json.loads(policy_json.read_text())
        digests.append((record["checkpoint_sha256"], policy_json.stat().st_mtime_ns))
    assert digests[0][0] != digests[1][0] == weights_digest(ck)     # cloned again from the new weights
    assert digests[2] == digests[1]                                  # same weights: the policy is kept
    assert sorted(p.name for p in (tmp_path / "out" / "evals").iterdir()) == ["toggle_t3.json"]


def test_every_training_seed_clones_its_own_policy_and_the_report_spreads_them(tmp_path):
    """`--seeds 0 1`: one policy per seed from the same demonstrations (seed 0 under the single-seed name, so a
    finished single-seed run is reused), different weights, and report cells of mean ± std with each seed's rate."""
    from tacsim.tasks.experiment import run_all

    out = tmp_path / "out"
    res = run_all(out, None, "quick", parts=("toggle",), workers=1, arms=("scratch",), seeds=(0, 1))
    assert set(res) == {("toggle", "scratch", 0), ("toggle", "scratch", 1)}
    pols = out / "policies"
    assert sorted(p.name for p in pols.iterdir()) == ["toggle_scratch", "toggle_scratch_seed1"]
    assert (pols / "toggle_scratch" / "policy.pt").read_bytes() != (pols / "toggle_scratch_seed1" / "policy.pt").read_bytes()
    assert json.loads((pols / "toggle_scratch_seed1" / "policy.json").read_text())["seed"] == 1
    report = (out / "REPORT.md").read_text()
    assert "mean ± std over the training seeds 0, 1" in report
    row = next(line for line in report.splitlines() if line.startswith("| toggle |"))
    rates = [100 * res[("toggle", "scratch", s)]["success"] for s in (0, 1)]
    assert f"({rates[0]:.0f} / {rates[1]:.0f})" in row
