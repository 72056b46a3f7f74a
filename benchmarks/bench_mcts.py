"""Speed of the batched Gumbel search (mcts.py, paper §3.2): root-simulations per second = B * n / wall s.

Part 1 times the search alone, with a recurrent_fn whose cost is negligible (a few element-wise ops),
for discrete actions (A = 16) and continuous candidates (K = 16, action_dim 3). Part 2 runs the same search
with the real ObjectZeroNet (K = 5 slots, D = 64, H = 128, heads not zero-initialised so priors and values
vary) and splits the wall time into the network (initial_inference + every recurrent_fn call) and the rest
(the tree).
Targets: the tree alone reaches 2.8e5 root-simulations/s at B = 1536, n = 32 (what EZ-V2's C++
tree does single-threaded), and at B >= 256 the tree costs less than the network.

Each time is the minimum over `repeats` searches after a warm-up (the least disturbed by other jobs).

`--mctx` adds mctx's gumbel_muzero_policy (jitted on JAX's CPU backend, one XLA thread) on the same trivial
discrete problem beside ours in part 1: the reference the search is checked against. mctx is a benchmark-only
install (`pip install mctx`, best in a venv made with --system-site-packages, as it may pull another numpy);
nothing in minizero or its tests needs it.

Run: python benchmarks/bench_mcts.py                 (1 torch thread, both parts)
     python benchmarks/bench_mcts.py --threads 2 --no-net
     python benchmarks/bench_mcts.py --mctx --no-net  (ours beside mctx)
"""
import os

import time
from dataclasses import dataclass, field

import torch
import tyro

from minizero.mcts import Root, gumbel_search, recurrent_fn_from_net


@dataclass
class Args:
    """Benchmark settings."""

    batches: list[int] = field(default_factory=lambda: [1, 16, 256, 1024, 1536])
    """numbers of roots B searched together"""
    net_batches: list[int] = field(default_factory=lambda: [1, 16, 256, 1024])
    """B for the real-network part (slower: one GNN call per simulation)"""
    num_simulations: int = 32
    """simulations n per search (paper: 32)"""
    num_considered: int = 16
    """m, actions considered at the root (paper: 16)"""
    num_actions: int = 16
    """discrete A; continuous searches use 4 + 12 = 16 candidates"""
    action_dim: int = 3
    """continuous action size (Object Reaching: 3)"""
    threads: int = 1
    """torch threads; 1 by default: on a shared 2-core machine two threads stall on each other"""
    repeats: int = 5
    """timed searches per setting (the minimum is reported)"""
    net: bool = True
    """also run part 2 with ObjectZeroNet"""
    device: str = "auto"
    """'auto' = cuda if available, else cpu"""
    mctx: bool = False
    """also time mctx's gumbel_muzero_policy on part 1's discrete problem (needs `pip install mctx`)"""


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, repeats, device):
    """Minimum wall seconds of fn() over `repeats` calls after one warm-up call, and fn's last result."""
    out = fn()
    best = float("inf")
    for _ in range(repeats):
        sync(device)
        t = time.perf_counter()
        out = fn()
        sync(device)
        best = min(best, time.perf_counter() - t)
    return best, out


def trivial_problem(B, A, action_dim, continuous, device):
    """Cheap model: the state is a scalar that each action nudges; value sin, reward cos of it."""
    g = torch.Generator().manual_seed(0)
    state = torch.randn(B, 1, generator=g).to(device)
    if continuous:
        mu, sigma = torch.randn(B, action_dim, generator=g).to(device), torch.ones(B, action_dim, device=device)
        policy = (mu, sigma)
        def rec(s, a):
            nxt = s + 0.1 * a[:, :1]
            return torch.cos(nxt[:, 0]), torch.sin(nxt[:, 0]), policy, nxt
    else:
        policy = torch.randn(B, A, generator=g).to(device)
        def rec(s, a):
            nxt = s + 0.1 * a[:, None]
            return torch.cos(nxt[:, 0]), torch.sin(nxt[:, 0]), policy, nxt
    return Root(value=torch.sin(state[:, 0]), policy=policy, state=state), rec


def mctx_seconds(B, A, n, m, repeats, threads):
    """Minimum wall seconds of one jitted mctx.gumbel_muzero_policy call on part 1's trivial discrete problem (the
    same state, nudges, sin value and cos reward), after the compiling call."""
    import jax
    import jax.numpy as jnp
    import mctx
    state = jax.random.normal(jax.random.PRNGKey(0), (B, 1))
    logits = jax.random.normal(jax.random.PRNGKey(1), (B, A))

    def recurrent_fn(params, rng, action, s):
        nxt = s + 0.1 * action[:, None].astype(s.dtype)
        out = mctx.RecurrentFnOutput(reward=jnp.cos(nxt[:, 0]), discount=jnp.full((B,), 0.99),
                                     prior_logits=logits, value=jnp.sin(nxt[:, 0]))
        return out, nxt

    root = mctx.RootFnOutput(prior_logits=logits, value=jnp.sin(state[:, 0]), embedding=state)
    search = jax.jit(lambda key: mctx.gumbel_muzero_policy(
        params=(), rng_key=key, root=root, recurrent_fn=recurrent_fn, num_simulations=n,
        max_num_considered_actions=m).action)
    search(jax.random.PRNGKey(0)).block_until_ready()
    best = float("inf")
    for r in range(repeats):
        t = time.perf_counter()
        search(jax.random.PRNGKey(r + 1)).block_until_ready()
        best = min(best, time.perf_counter() - t)
    return best


def part1(args, device):
    print(f"\nPart 1: search alone (trivial recurrent_fn), n = {args.num_simulations}, m = {args.num_considered}")
    print(f"{'B':>6} | {'discrete ms':>11} | {'root-sims/s':>11} | {'continuous ms':>13} | {'root-sims/s':>11}")
    rows = []
    for B in args.batches:
        cells = []
        for continuous in (False, True):
            root, rec = trivial_problem(B, args.num_actions, args.action_dim, continuous, device)
            gen = torch.Generator(device=device).manual_seed(0)
            sec, _ = timed(lambda: gumbel_search(root, rec, args.num_simulations, args.num_considered,
                                                 generator=gen), args.repeats, device)
            cells.append((sec, B * args.num_simulations / sec))
        (ds, dr), (cs, cr) = cells
        line = f"{B:>6} | {ds * 1e3:>11.1f} | {dr:>11.3g} | {cs * 1e3:>13.1f} | {cr:>11.3g}"
        if args.mctx:
            ms = mctx_seconds(B, args.num_actions, args.num_simulations, args.num_considered, args.repeats,
                              args.threads)
            line += f" | mctx discrete {ms * 1e3:.2f} ms, {B * args.num_simulations / ms:.3g} root-sims/s"
        print(line, flush=True)
        rows.append((B, cells))
    return rows


def part2(args, device):
    from minizero.gnn import NetConfig, ObjectZeroNet  # only this part needs the network
    print(f"\nPart 2: search with ObjectZeroNet (K=5, D=64, H=128), n = {args.num_simulations}")
    print(f"{'B':>6} | {'action':>10} | {'search ms':>9} | {'network ms':>10} | {'tree ms':>8} | "
          f"{'tree share':>10} | {'root-sims/s':>11}")
    rows = []
    for continuous in (False, True):
        kw = dict(action_dim=args.action_dim) if continuous else dict(num_actions=args.num_actions)
        net = ObjectZeroNet(NetConfig(num_slots=5, slot_dim=64, hidden=128, zero_init_heads=False, **kw))
        net = net.to(device).eval()
        for B in args.net_batches:
            slots = torch.randn(B, 5, 64, generator=torch.Generator().manual_seed(B)).to(device)
            inner = recurrent_fn_from_net(net)
            spent = [0.0]
            def rec(s, a):  # times the network inside the search
                sync(device)
                t = time.perf_counter()
                out = inner(s, a)
                sync(device)
                spent[0] += time.perf_counter() - t
                return out
            gen = torch.Generator(device=device).manual_seed(0)
            def run():  # the root's initial_inference counts as network time too
                sync(device)
                t = time.perf_counter()
                with torch.no_grad():
                    root = net.initial_inference(slots)
                sync(device)
                spent[0] = time.perf_counter() - t
                out = gumbel_search(root, rec, args.num_simulations, args.num_considered, generator=gen)
                return out, spent[0]
            # keep the network time of the fastest run so the split is consistent
            best = None
            run()
            for _ in range(max(1, args.repeats // 2)):
                sync(device)
                t = time.perf_counter()
                _, net_s = run()
                sync(device)
                wall = time.perf_counter() - t
                if best is None or wall < best[0]:
                    best = (wall, net_s)
            wall, net_s = best
            tree_s = wall - net_s
            name = "continuous" if continuous else "discrete"
            print(f"{B:>6} | {name:>10} | {wall * 1e3:>9.1f} | {net_s * 1e3:>10.1f} | {tree_s * 1e3:>8.1f} | "
                  f"{tree_s / wall:>10.0%} | {B * args.num_simulations / wall:>11.3g}")
            rows.append((B, name, wall, net_s, tree_s))
    return rows


def check_mctx(threads):
    """Import jax and mctx before any timing (one XLA CPU thread when ours has one), or exit naming the install."""
    if threads == 1:  # before jax is imported
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    try:
        import jax  # noqa: F401
        import mctx  # noqa: F401
    except ImportError as e:
        raise SystemExit(f"--mctx needs jax and mctx ({e}): pip install mctx (a benchmark-only install)")


def main(args: Args):
    if args.mctx:
        check_mctx(args.threads)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if args.device == "auto" else args.device))
    torch.set_num_threads(args.threads)
    print(f"device {device}, torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    rows = part1(args, device)
    target = 2.8e5
    for B, ((_, dr), (_, cr)) in rows:
        if B >= 1536:
            print(f"target 2.8e5 root-sims/s at B = {B}: discrete {dr:.3g} ({'met' if dr >= target else 'NOT met'}), "
                  f"continuous {cr:.3g} ({'met' if cr >= target else 'NOT met'})")
    if args.net:
        for B, name, wall, net_s, tree_s in part2(args, device):
            if B >= 256:
                print(f"B = {B} {name}: tree {'below' if tree_s < net_s else 'ABOVE'} network time "
                      f"({tree_s * 1e3:.0f} vs {net_s * 1e3:.0f} ms)")


if __name__ == "__main__":
    main(tyro.cli(Args))
