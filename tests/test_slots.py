"""Tests for minizero/slots.py on synthetic images (coloured squares on a background with known masks)."""
import csv
import dataclasses

import numpy as np
import pytest
import torch

from minizero.pretrain_slots import (EvaluateArgs, PretrainArgs, distinct_slots, evaluate, linear_probe, load_frames,
                                     pretrain, warm_start)
from minizero.slots import (DINOSAUR, SLATE, DinosaurConfig, SlateConfig, SlotAttention, SlotsExtractor, best_overlaps,
                            fg_ari, load_checkpoint, mean_best_overlap, save_checkpoint, slot_consistency, to_image)

TINY_SLATE = SlateConfig(image_size=32, vocab_size=16, num_slots=4, slot_dim=16, mlp_dim=32, d_model=16,
                         num_layers=1, num_heads=2)
TINY_DINO = DinosaurConfig(image_size=32, num_slots=4, slot_dim=16, mlp_dim=32, decoder_dim=32, decoder_layers=2,
                           feature_dim=16)


def squares(n: int, size: int = 32, num_objects: int = 3, seed: int = 0, episode_len: int = 4):
    """n frames of `num_objects` coloured squares on grey; masks 0 = background, i = square i (drawn in order)."""
    rng = np.random.default_rng(seed)
    frames = np.full((n, size, size, 3), 60, np.uint8)
    masks = np.zeros((n, size, size), np.uint8)
    colours = np.array([[230, 40, 40], [40, 220, 40], [40, 60, 230], [230, 220, 40]], np.uint8)
    for i in range(n):
        for o in range(num_objects):
            s = rng.integers(size // 6, size // 3)
            y, x = rng.integers(0, size - s, 2)
            frames[i, y:y + s, x:x + s] = colours[o]
            masks[i, y:y + s, x:x + s] = o + 1
    return {"frames": frames, "masks": masks, "episode": (np.arange(n) // episode_len).astype(np.int32)}


@pytest.fixture(scope="module")
def data():
    return squares(16)


# ---------------------------------------------------------------- shapes
def test_output_shapes(data):
    x = to_image(data["frames"][:5])
    assert x.shape == (5, 3, 32, 32) and 0 <= x.min() and x.max() <= 1
    sa = SlotAttention(input_dim=8, num_slots=4, slot_dim=16, mlp_dim=32)
    slots, attn = sa(torch.randn(5, 10, 8))
    assert slots.shape == (5, 4, 16) and attn.shape == (5, 4, 10)
    out = SLATE(TINY_SLATE)(x)
    assert out["slots"].shape == (5, 4, 16) and out["masks"].shape == (5, 4, 64) and out["recon"].shape == x.shape
    cnn = SLATE(dataclasses.replace(TINY_SLATE, encoder="cnn"))            # Slot Attention over a stride-2 CNN
    out = cnn(x)
    assert out["slots"].shape == (5, 4, 16) and out["masks"].shape == (5, 4, 256)
    assert SlotsExtractor(cnn, device="cpu").step(data["frames"][:5], return_masks=True)[1].shape == (5, 4, 32, 32)
    with pytest.raises(ValueError, match="encoder must be"):
        SLATE(dataclasses.replace(TINY_SLATE, encoder="resnet"))
    out = DINOSAUR(TINY_DINO)(x)
    assert out["slots"].shape == (5, 4, 16) and out["masks"].shape == (5, 4, 64) and out["loss"].ndim == 0
    pixels = DINOSAUR(dataclasses.replace(TINY_DINO, backbone="pixels", patch_size=2))   # reconstructs 2x2 pixel patches
    out = pixels(x)
    assert out["masks"].shape == (5, 4, 256) and pixels.features(x).shape == (5, 256, 12)
    torch.testing.assert_close(pixels.features(x)[:, 0, :4], x[:, 0, 0:2, 0:2].flatten(1))  # patch 0, red channel
    with pytest.raises(ValueError, match="backbone must be"):
        DINOSAUR(dataclasses.replace(TINY_DINO, backbone="resnet"))
    for model in (SLATE(TINY_SLATE), DINOSAUR(TINY_DINO), pixels):
        ex = SlotsExtractor(model, device="cpu")
        assert (ex.num_slots, ex.slot_dim) == (4, 16)
        assert ex.step(data["frames"][:5]).shape == (5, 4, 16)
        slots, masks = ex.step(data["frames"][:5], return_masks=True)
        assert masks.shape == (5, 4, 32, 32)
        torch.testing.assert_close(masks.sum(1), torch.ones(5, 32, 32))  # masks sum to 1 over slots
        assert masks.min() >= 0


def test_bad_observations_raise():
    ex = SlotsExtractor(SLATE(TINY_SLATE), device="cpu")
    with pytest.raises(ValueError, match="uint8"):
        ex.step(np.zeros((2, 32, 32, 3), np.float32))
    with pytest.raises(ValueError, match="trained on 32x32"):
        ex.step(np.zeros((2, 64, 64, 3), np.uint8))
    ex.step(np.zeros((2, 32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match="reset"):
        ex.step(np.zeros((3, 32, 32, 3), np.uint8))


# ---------------------------------------------------------------- Slot Attention properties
def test_slot_attention_permutation_properties():
    torch.manual_seed(0)
    sa = SlotAttention(input_dim=8, num_slots=5, slot_dim=16, mlp_dim=32)
    inputs, init = torch.randn(3, 12, 8), torch.randn(3, 5, 16)
    slots, attn = sa(inputs, init)
    perm_k, perm_n = torch.randperm(5), torch.randperm(12)
    slots_k, attn_k = sa(inputs, init[:, perm_k])                 # equivariant to permuting initial slots
    torch.testing.assert_close(slots_k, slots[:, perm_k], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(attn_k, attn[:, perm_k], atol=1e-5, rtol=1e-4)
    slots_n, attn_n = sa(inputs[:, perm_n], init)                 # invariant to permuting inputs
    torch.testing.assert_close(slots_n, slots, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(attn_n, attn[:, :, perm_n], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(attn.sum(1), torch.ones(3, 12), atol=1e-5, rtol=1e-4)  # softmax over slots (+eps)


def test_learned_slot_init_is_deterministic_and_trains_its_slots_through_the_last_iteration_only():
    """BO-QSA: K learned starting slots (no noise); the gradient of the output w.r.t. them is the gradient w.r.t. the
    slots that enter the last iteration, as if that iteration alone had started from them."""
    torch.manual_seed(0)
    sa = SlotAttention(input_dim=8, num_slots=4, slot_dim=16, mlp_dim=32, init="learned")
    inputs = torch.randn(3, 10, 8)
    out = sa(inputs)[0]
    torch.testing.assert_close(sa(inputs)[0], out)                    # no sampling
    assert not torch.allclose(out[:, 0], out[:, 1])                   # the slots start apart
    with torch.no_grad():
        before_last = sa(inputs, sa.init_slots(3), iters=2)[0]
    before_last.requires_grad_(True)
    last = sa(inputs, before_last, iters=1)[0]
    torch.testing.assert_close(last, out)                             # the same forward pass
    w = torch.randn_like(out)
    (out * w).sum().backward()
    (last * w).sum().backward()
    torch.testing.assert_close(sa.queries.grad[0], before_last.grad.sum(0))
    with pytest.raises(ValueError, match="slot init 'fixed' is not known"):
        SlotAttention(8, 4, 16, 32, init="fixed")


def test_slot_attention_starts_from_given_slots():
    torch.manual_seed(0)
    sa = SlotAttention(input_dim=8, num_slots=3, slot_dim=16, mlp_dim=32)
    inputs, init = torch.randn(2, 7, 8), torch.randn(2, 3, 16)
    assert torch.equal(sa(inputs, init, iters=0)[0], init)
    # one iteration by hand from init
    x = sa.norm_inputs(inputs)
    k, v = sa.to_k(x), sa.to_v(x)
    attn = torch.softmax(torch.einsum("bkd,bnd->bkn", sa.to_q(sa.norm_slots(init)), k) / 4.0, dim=1) + 1e-8
    upd = torch.einsum("bkn,bnd->bkd", attn / attn.sum(2, keepdim=True), v)
    manual = sa.gru(upd.reshape(-1, 16), init.reshape(-1, 16)).reshape(2, 3, 16)
    manual = manual + sa.mlp(sa.norm_mlp(manual))
    torch.testing.assert_close(sa(inputs, init, iters=1)[0], manual)
    assert not torch.allclose(sa(inputs, None, iters=1)[0], manual)   # a fresh sample starts elsewhere
    with pytest.raises(ValueError, match="initial slots"):
        sa(inputs, torch.randn(2, 4, 16))


def test_extractor_preinitialises_and_resets(data):
    model = SLATE(TINY_SLATE).eval()
    ex = SlotsExtractor(model, device="cpu")
    obs = data["frames"][:3]
    s1 = ex.step(obs)
    s2 = ex.step(obs)
    with torch.no_grad():
        expected = model.encode(to_image(obs), s1)[0]            # step t+1 starts from the slots of step t
    torch.testing.assert_close(s2, expected)
    ex.reset(indices=[1])                                          # only entry 1 restarts from a fresh sample
    assert torch.equal(ex.slots[[0, 2]], s2[[0, 2]]) and not torch.equal(ex.slots[1], s2[1])
    ex.reset()
    assert ex.slots is None


def test_a_model_with_learned_starting_slots_starts_every_step_from_them_unless_told(data):
    import dataclasses
    model = SLATE(dataclasses.replace(TINY_SLATE, slot_init="learned")).eval()
    obs, other = data["frames"][:3], data["frames"][3:6]
    ex = SlotsExtractor(model, device="cpu")
    assert not ex.preinit and SlotsExtractor(SLATE(TINY_SLATE), device="cpu").preinit
    ex.step(other)
    with torch.no_grad():
        fresh = model.encode(to_image(obs), None)[0]
    torch.testing.assert_close(ex.step(obs), fresh)               # the previous frames do not matter
    carry = SlotsExtractor(model, device="cpu", preinit=True)
    s1 = carry.step(other)
    with torch.no_grad():
        carried = model.encode(to_image(obs), s1)[0]
    torch.testing.assert_close(carry.step(obs), carried)
    assert not torch.allclose(carried, fresh, atol=1e-4)          # the two rules differ on these frames


def test_extractor_reset_refuses_indices_outside_the_batch(data):
    ex = SlotsExtractor(SLATE(TINY_SLATE).eval(), device="cpu")
    with pytest.raises(ValueError, match=r"reset indices \[-1\]"):
        ex.reset([-1])                                             # before any step: a negative index is still wrong
    s = ex.step(data["frames"][:3])
    for bad in ([3], [-1], [0, 5]):
        with pytest.raises(ValueError, match=r"not batch entries 0\.\.2"):
            ex.reset(bad)
        assert torch.equal(ex.slots, s)                            # nothing was reset
    ex.reset([])                                                   # no env starts again: nothing changes
    assert torch.equal(ex.slots, s)


# ---------------------------------------------------------------- metrics
def test_fg_ari_properties(data):
    true = torch.as_tensor(data["masks"]).long()
    torch.testing.assert_close(fg_ari(true, true), torch.ones(16, dtype=torch.float64))
    relabel = torch.tensor([7, 2, 0, 5])[true]                     # any relabelling is the same segmentation
    torch.testing.assert_close(fg_ari(true, relabel), torch.ones(16, dtype=torch.float64))
    background_noise = torch.where(true == 0, torch.randint(0, 4, true.shape), relabel)
    torch.testing.assert_close(fg_ari(true, background_noise), torch.ones(16, dtype=torch.float64))  # bg ignored
    soft = torch.nn.functional.one_hot(relabel, 8).permute(0, 3, 1, 2).float()   # masks [B, K, H, W] via argmax
    torch.testing.assert_close(fg_ari(true, soft), torch.ones(16, dtype=torch.float64))
    random = fg_ari(true, torch.randint(0, 4, true.shape, generator=torch.Generator().manual_seed(0)))
    assert random.abs().mean() < 0.05
    merged = fg_ari(true, (true > 0).long())                       # all objects in one slot
    assert merged.max() < 0.5
    assert torch.isnan(fg_ari(torch.zeros(1, 4, 4), torch.zeros(1, 4, 4)))[0]  # no foreground: undefined
    assert mean_best_overlap(true, relabel) == pytest.approx(1.0)
    assert mean_best_overlap(true, (true > 0).long()) < 0.9


def test_robot_merged_into_the_background_keeps_fg_ari_but_not_its_best_iou():
    """The failure FG-ARI cannot see (it ignores background pixels): object 1 shares the background's slot."""
    true = torch.zeros(2, 8, 8, dtype=torch.long)
    true[:, :4, :4], true[:, 5:, 5:], true[1, 5:, :2] = 1, 2, 3              # object 3 only in image 1
    merged = true.clone()
    merged[true == 1] = 0                                                    # the robot in the background slot
    torch.testing.assert_close(fg_ari(true, merged), torch.ones(2, dtype=torch.float64))
    best, present = best_overlaps(true, merged)
    assert present.tolist() == [[True, True, False], [True, True, True]]
    assert (best[:, 1:][present[:, 1:]] == 1).all()                          # the other objects are exact
    torch.testing.assert_close(best[:, 0], torch.tensor([16 / 55, 16 / 49]))  # its best: the background slot


def test_slot_consistency():
    true = torch.as_tensor(squares(5, num_objects=2)["masks"]).long()
    masks = torch.nn.functional.one_hot(true, 3).permute(0, 3, 1, 2).float()   # slot k = object k at every step
    assert slot_consistency(masks, true) == (8, 8)
    swapped = masks.clone()
    swapped[2] = masks[2, [0, 2, 1]]                               # objects 1 and 2 swap slots at step 2
    assert slot_consistency(swapped, true) == (6, 8)


# ---------------------------------------------------------------- training and checkpoints
def test_slate_training_lowers_loss(data):
    torch.manual_seed(0)
    model = SLATE(TINY_SLATE)
    x = to_image(data["frames"][:8])

    def loss():
        model.eval()
        torch.manual_seed(1)                                       # same Gumbel noise before and after
        with torch.no_grad():
            return float(model(x, tau=1.0)["loss"])

    before = loss()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    for _ in range(30):
        out = model(x, tau=1.0)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    assert loss() < 0.8 * before


def test_checkpoint_roundtrip_and_errors(tmp_path, data):
    torch.manual_seed(0)
    model = SLATE(TINY_SLATE).eval()
    path = str(tmp_path / "slate.pt")
    save_checkpoint(path, model, {"env": "Synthetic"})
    loaded, meta = load_checkpoint(path, expect="slate")
    assert meta == {"env": "Synthetic"}
    init = torch.randn(2, 4, 16)
    x = to_image(data["frames"][:2])
    torch.testing.assert_close(loaded.encode(x, init)[0], model.encode(x, init)[0])
    assert SlotsExtractor.from_checkpoint(path, device="cpu").num_slots == 4
    with pytest.raises(ValueError, match="'slate' model but 'dinosaur' was expected"):
        load_checkpoint(path, expect="dinosaur")
    (tmp_path / "corrupt.pt").write_bytes(open(path, "rb").read()[:100])
    with pytest.raises(ValueError, match="could not read"):
        load_checkpoint(str(tmp_path / "corrupt.pt"))
    learned = SLATE(dataclasses.replace(TINY_SLATE, slot_init="learned")).eval()   # BO-QSA's starting slots
    save_checkpoint(str(tmp_path / "learned.pt"), learned, {})
    ex = SlotsExtractor.from_checkpoint(str(tmp_path / "learned.pt"), device="cpu")
    with torch.no_grad():
        first = learned.encode(x)[0]
    assert torch.equal(ex.step(data["frames"][:2]), first)                 # no noise: the same slots
    ex.reset([1])                                                          # env 1 starts again from the learned slots
    assert torch.equal(ex.step(data["frames"][:2])[1], first[1])
    torch.save({"state_dict": model.state_dict()}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a minizero slots checkpoint"):
        SlotsExtractor.from_checkpoint(str(tmp_path / "foreign.pt"))


def test_a_checkpoint_of_another_env_or_scene_is_refused_for_an_agent(tmp_path):
    """Slots describe the frames they were pretrained on: an agent's env must match the checkpoint's, and for an
    env whose look has changed (envs.SCENES) so must the scene; scoring (no env given) still loads any of them."""
    from minizero.envs import SCENES
    model = SLATE(TINY_SLATE).eval()
    for name, meta in (("now", {"env": "ObjectReaching", "scene": SCENES["ObjectReaching"]}),
                       ("earlier", {"env": "ObjectReaching"}), ("other", {"env": "Shapes2D", "scene": ""})):
        save_checkpoint(str(tmp_path / f"{name}.pt"), model, meta)
    assert SlotsExtractor.from_checkpoint(str(tmp_path / "now.pt"), "cpu", env="ObjectReaching").num_slots == 4
    with pytest.raises(ValueError, match="earlier ObjectReaching scene.*pretrain_slots.py pretrain --env ObjectReaching"):
        SlotsExtractor.from_checkpoint(str(tmp_path / "earlier.pt"), "cpu", env="ObjectReaching")
    with pytest.raises(ValueError, match="pretrained on Shapes2D frames, not ObjectReaching"):
        load_checkpoint(str(tmp_path / "other.pt"), env="ObjectReaching")
    assert load_checkpoint(str(tmp_path / "other.pt"), env="Shapes2D")[1]["env"] == "Shapes2D"
    assert load_checkpoint(str(tmp_path / "earlier.pt"))[1] == {"env": "ObjectReaching"}


def test_pretrain_and_evaluate_entry_points(tmp_path):
    """The CLI path end to end on a synthetic npz: a few steps, a checkpoint + CSV, then evaluate."""
    frames = tmp_path / "frames.npz"
    np.savez(frames, **squares(40, size=32))
    out = str(tmp_path / "ckpt.pt")
    args = PretrainArgs(env="Synthetic", model="slate", num_slots=4, vocab_size=16, slot_dim=16, steps=3,
                        batch_size=4, eval_every=2, frames_path=str(frames), out=out, device="cpu")
    pretrain(args)
    log = open(out.removesuffix(".pt") + ".csv").read().splitlines()
    assert log[0].startswith("step,") and len(log) == 3             # header + steps 2 and 3
    metrics = evaluate(EvaluateArgs(checkpoint=out, frames_path=str(frames), episodes=2, device="cpu"))
    assert 0 <= metrics["mbo"] <= 1 and -1 <= metrics["fg_ari"] <= 1
    assert 0 <= metrics["consistency_preinit"] <= 1
    assert 1 <= metrics["distinct_slots"] <= 4                          # of K 4, averaged over the frames
    assert (tmp_path / "ckpt_attention.png").stat().st_size > 1000
    pretrain(PretrainArgs(env="Synthetic", model="dinosaur", num_slots=4, slot_dim=16, steps=2, ae_steps=2,
                          batch_size=4, eval_every=2, frames_path=str(frames), out=str(tmp_path / "d.pt"), device="cpu",
                          slot_init="learned"))
    dino, meta = load_checkpoint(str(tmp_path / "d.pt"), expect="dinosaur")
    assert meta["steps"] == 2 and dino.slot_attention.init == "learned"


def test_randomized_colors_only_for_object_reaching():
    with pytest.raises(ValueError, match="ObjectReaching only"):
        load_frames("Shapes2D", 10, 0, randomize_colors="cubes")
    # the pretrain CLI's choices are the env's modes (a mode added to one and not the other fails here)
    import typing
    from minizero.envs import RANDOMIZE_COLORS
    assert typing.get_args(typing.get_type_hints(PretrainArgs)["randomize_colors"]) == RANDOMIZE_COLORS


def test_pretrain_resume_continues_steps(tmp_path):
    frames = tmp_path / "frames.npz"
    np.savez(frames, **squares(24, size=32))
    out = str(tmp_path / "r.pt")
    kw = dict(env="Synthetic", num_slots=4, vocab_size=16, slot_dim=16, batch_size=4, eval_every=2,
              frames_path=str(frames), out=out, device="cpu")
    pretrain(PretrainArgs(steps=2, **kw))
    log = out.removesuffix(".pt") + ".csv"
    lines = open(log).read().splitlines()                                  # a log written before a column was added
    open(log, "w").write("\n".join(",".join(r.split(",")[:-1]) for r in lines) + "\n")
    pretrain(PretrainArgs(steps=4, resume=out, **kw))
    assert load_checkpoint(out)[1]["steps"] == 4
    rows = list(csv.DictReader(open(log)))
    assert [r["step"] for r in rows] == ["2", "4"] and all(None not in r for r in rows)   # rows fit the header
    assert rows[0]["val_distinct_slots"] == "" and rows[1]["val_distinct_slots"] != ""
    source = load_checkpoint(out)[0]
    cnn = SLATE(dataclasses.replace(source.cfg, encoder="cnn"))            # warm start a 'cnn' model from it
    before = cnn.cnn[0][0].weight.clone()
    assert warm_start(cnn, out) == len(source.state_dict())
    assert torch.equal(cnn.dvae.encoder[0][0].weight, source.dvae.encoder[0][0].weight)
    assert torch.equal(cnn.decoder[0].qkv.weight, source.decoder[0].qkv.weight)
    assert torch.equal(cnn.cnn[0][0].weight, before)                       # new parts keep their init
    assert [r.split(",")[0] for r in open(out.removesuffix(".pt") + ".csv").read().splitlines()] == ["step", "2", "4"]


def test_pretrain_keeps_the_best_state_whose_slots_differ(tmp_path, monkeypatch):
    """<name>_best.pt holds the evaluation with the highest mBO, across a resume, skipping states whose slots are all
    alike (one distinct slot: their argmax masks are rounding noise however well they score)."""
    import minizero.pretrain_slots as ps
    frames = tmp_path / "frames.npz"
    np.savez(frames, **squares(24, size=32))
    scripted = iter([(0.2, 3.0), (0.5, 1.0), (0.3, 3.0), (0.1, 3.0), (0.25, 2.0)])        # (mBO, distinct) at 2..10
    monkeypatch.setattr(ps, "discovery_metrics", lambda *a, **k: dict(zip(("mbo", "distinct_slots"), next(scripted)),
                                                                      fg_ari=0.0, best_iou_by_id={}))
    out = str(tmp_path / "b.pt")
    kw = dict(env="Synthetic", num_slots=4, vocab_size=16, slot_dim=16, batch_size=4, eval_every=2,
              frames_path=str(frames), out=out, device="cpu")
    pretrain(PretrainArgs(steps=6, **kw))
    pretrain(PretrainArgs(steps=10, resume=out, **kw))
    rows = list(csv.DictReader(open(out.removesuffix(".pt") + ".csv")))
    assert [(r["step"], r["val_mbo"], r["val_distinct_slots"]) for r in rows][:2] == [("2", "0.2", "3.0"), ("4", "0.5", "1.0")]
    best = load_checkpoint(out.removesuffix(".pt") + "_best.pt")[1]
    assert (best["steps"], best["val_mbo"]) == (6, 0.3)
    assert load_checkpoint(out)[1]["steps"] == 10


def test_sequence_windows_stay_inside_one_episode():
    from minizero.pretrain_slots import window_starts
    episode = torch.tensor([0, 0, 0, 1, 1, 2, 3, 3, 3, 3])
    assert window_starts(episode, 1).tolist() == list(range(10))
    assert window_starts(episode, 2).tolist() == [0, 1, 3, 6, 7, 8]
    assert window_starts(episode, 3).tolist() == [0, 6, 7]
    assert window_starts(episode, 5).tolist() == []


def test_a_training_pass_starts_from_the_given_slots(data):
    """SLATE.forward(slots=...) runs Slot Attention from those slots, as the extractor's pre-initialised step does."""
    torch.manual_seed(0)
    model = SLATE(dataclasses.replace(TINY_SLATE, encoder="cnn")).eval()   # its slots do not depend on the tokens
    x = to_image(data["frames"][:4])
    start = torch.randn(4, 4, 16)
    with torch.no_grad():
        given = model(x, slots=start)["slots"]
        assert torch.allclose(given, model.encode(x, start)[0])
        assert not torch.allclose(given, model(x)["slots"])


def test_sequence_pretraining_trains_through_the_carried_slots(tmp_path):
    frames = tmp_path / "frames.npz"
    np.savez(frames, **squares(40, size=32, episode_len=5))
    out = str(tmp_path / "seq.pt")
    pretrain(PretrainArgs(env="Synthetic", num_slots=4, vocab_size=16, slot_dim=16, steps=3, batch_size=2, seq_len=3,
                          eval_every=3, frames_path=str(frames), out=out, device="cpu"))
    model, meta = load_checkpoint(out)
    assert meta["steps"] == 3 and meta["args"]["seq_len"] == 3
    with pytest.raises(ValueError, match="seq_len"):
        pretrain(PretrainArgs(env="Synthetic", num_slots=4, vocab_size=16, slot_dim=16, steps=1, seq_len=0,
                              frames_path=str(frames), out=out, device="cpu"))


def test_linear_probe_reads_a_linear_signal_on_held_out_rows_and_not_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 40))
    train = np.arange(600) < 450
    y = x[:, :2] @ np.array([[3.0, -1.0], [0.5, 2.0]]) + 10.0                       # linear in two features
    err = np.abs(linear_probe(x, y, train)[~train] - y[~train]).mean()
    assert err < 0.05
    noise = rng.normal(size=(600, 2))                                               # unrelated to x
    guess = np.abs(noise[train].mean(0) - noise[~train]).mean()
    assert np.abs(linear_probe(x, noise, train)[~train] - noise[~train]).mean() > 0.95 * guess


def test_evaluate_on_object_reaching_frames_reports_objects_and_the_position_probes(tmp_path):
    from minizero.envs import collect_frames
    frames = tmp_path / "or.npz"
    np.savez(frames, **collect_frames("ObjectReaching", 80, seed=2, size=32, progress=False))
    out = str(tmp_path / "or.pt")
    pretrain(PretrainArgs(env="ObjectReaching", model="slate", num_slots=4, vocab_size=16, slot_dim=16, steps=2,
                          batch_size=4, eval_every=2, frames_path=str(frames), out=out, device="cpu"))
    metrics = evaluate(EvaluateArgs(checkpoint=out, frames_path=str(frames), episodes=1, device="cpu"))
    assert "finger" in metrics["best_iou_by_name"] and 0 <= metrics["background_share"]["finger"] <= 1
    assert np.isfinite(metrics["fingertip_px"]) and metrics["fingertip_px_mean_guess"] > 1.0
    assert np.isfinite(metrics["target_px"]) and metrics["target_px_mean_guess"] > 1.0


def test_distinct_slots_counts_duplicates_once():
    masks = torch.rand(2, 3, 8, 8).softmax(1)
    dup = torch.cat([masks, masks[:, :1] / 2, masks[:, 1:2] + 1e-4], dim=1)      # 5 slots, 2 copies of earlier ones
    assert distinct_slots(masks) == 3.0 and distinct_slots(dup) == 3.0
    assert distinct_slots(torch.full((4, 6, 8, 8), 1 / 6)) == 1.0                # uniform attention: one region


def test_tokens_used_counts_the_distinct_dvae_tokens_the_frames_take(data):
    from minizero.pretrain_slots import tokens_used
    torch.manual_seed(0)
    model = SLATE(TINY_SLATE).eval()
    last = model.dvae.encoder[-1]
    noise = np.random.default_rng(0).integers(0, 256, (8, 32, 32, 3), dtype=np.uint8)
    with torch.no_grad():
        last.bias.zero_()                                                  # the patches alone pick the tokens
    assert 1 < tokens_used(model, noise) <= TINY_SLATE.vocab_size
    with torch.no_grad():
        last.weight.zero_(); last.bias[3] = 1.0                            # every patch's argmax is token 3
    assert tokens_used(model, noise) == 1


def test_read_only_frames_are_read_without_a_warning(monkeypatch):
    """Envs may hand out read-only views of their frames; torch warns (once per process) on those unless they are
    copied first: torch.as_tensor must only ever see writable arrays."""
    real = torch.as_tensor
    seen = []
    monkeypatch.setattr(torch, "as_tensor", lambda x, *a, **k: seen.append(
        getattr(getattr(x, "flags", None), "writeable", True)) or real(x, *a, **k))
    frames = squares(2)["frames"]
    frames.flags.writeable = False
    x = to_image(frames)
    assert seen == [True] and x.shape == (2, 3, 32, 32) and torch.equal(x, to_image(frames.copy()))
