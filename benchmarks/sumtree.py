"""Benchmark: SumTree sample + priority-update throughput against flashbax and uniform.

For each capacity 2^k and batch size B, times a jitted ``lax.scan`` of ``--iters``
rounds of "draw B indices, then write B new priorities at them" (what a prioritised
learner does each gradient step), for

* ours: ``mjx_picker.replay.sum_tree`` (``sample`` + ``update``),
* flashbax's ``buffers.sum_tree`` (``stratified_sample`` + ``set_batch_bincount``),
  needs ``pip install 'mjx_picker[bench]'``,
* our uniform ring's index draw (``replay.uniform.sample_indices``), the floor.

Each figure is the median of ``--repeats`` timed calls after a warm-up, as draws
(samples + updates of one item) per second; ratios are against flashbax in the
same run. ``--parts`` adds our round's two halves timed alone, ``sample`` (B draws by
priority) and ``update`` (B priorities written at leaves as a draw returns them), with the
microseconds per round of each, so that a prioritised learner's extra cost per
gradient step can be put on one of them. Writes ``benchmarks/results/sumtree_<device>.json``.

    python benchmarks/sumtree.py                   # CPU defaults: 2^16..2^20
    python benchmarks/sumtree.py --max-log2 22     # on a GPU
    python benchmarks/sumtree.py --min-log2 20 --max-log2 20 --batches 16384 --parts   # PER-DDPG's preset
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import jax
import jax.numpy as jnp

from mjx_picker.bench import device_info, device_slug, median_time, versions
from mjx_picker.replay import sum_tree, uniform

RESULTS = Path(__file__).resolve().parent / "results"


def _loop(round_fn, iters):
    def run(carry):
        def one(c, _):
            state, key = c
            key, k = jax.random.split(key)
            return (round_fn(state, k), key), None

        return jax.lax.scan(one, carry, None, length=iters)[0]

    return jax.jit(run, donate_argnums=0)


def _ours_round(capacity, batch, iters, draw):
    """Rounds of ``draw(state, key) -> B indices`` then B new priorities written there, over a
    tree of ``capacity`` leaves of priority 1."""
    def round_fn(state, key):
        k1, k2 = jax.random.split(key)
        return sum_tree.update(state, draw(state, k1), jax.random.uniform(k2, (batch,), minval=0.1, maxval=2.0))

    return _loop(round_fn, iters), sum_tree.from_leaves(jnp.ones(capacity))


def ours(capacity, batch, iters):
    return _ours_round(capacity, batch, iters, lambda state, key: sum_tree.sample(state, key, batch)[0])


def ours_sample(capacity, batch, iters):
    """Our draw alone: B indices by priority, their sum folded into the tree's unused node 0
    so that no draw is dead code (node 0 is never read)."""
    def round_fn(state, key):
        idx, _ = sum_tree.sample(state, key, batch)
        return state.replace(nodes=state.nodes.at[0].add(jnp.sum(idx).astype(jnp.float32)))

    return _loop(round_fn, iters), sum_tree.from_leaves(jnp.ones(capacity))


def ours_update(capacity, batch, iters):
    """Our priority write alone, at B leaves in increasing order, one in each of B equal
    strata, as our stratified draw over equal priorities returns them."""
    def strata(state, key):
        u = (jnp.arange(batch) + jax.random.uniform(key, (batch,))) * (capacity / batch)
        return jnp.minimum(u.astype(jnp.int32), capacity - 1)

    return _ours_round(capacity, batch, iters, strata)


def flashbax_tree(capacity, batch, iters):
    from flashbax.buffers import sum_tree as fbx

    def round_fn(state, key):
        k1, k2 = jax.random.split(key)
        idx = fbx.stratified_sample(state, batch, k1)
        return fbx.set_batch_bincount(state, idx, jax.random.uniform(k2, (batch,), minval=0.1, maxval=2.0))

    state = fbx.set_batch_bincount(fbx.init(capacity), jnp.arange(capacity), jnp.ones(capacity))
    return _loop(round_fn, iters), state


def uniform_draw(capacity, batch, iters):
    example = {"x": jnp.zeros((1,))}
    state = uniform.init(example, capacity)
    state = state.replace(filled_rows=jnp.asarray(capacity, jnp.int32))

    def round_fn(state, key):
        rows, _ = uniform.sample_indices(state, key, batch)
        # Touch the indices so the draw is not dead code.
        return state.replace(write_row=(state.write_row + rows[0]) % capacity)

    return _loop(round_fn, iters), state


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--min-log2", type=int, default=16)
    parser.add_argument("--max-log2", type=int, default=None, help="default: 20 on CPU, 22 on GPU")
    parser.add_argument("--log2-step", type=int, default=2)
    parser.add_argument("--batches", default="256,1024,4096")
    parser.add_argument("--iters", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--parts", action="store_true", help="also time our sample and our update alone")
    parser.add_argument("--suffix", default="", help="appended to the result's file name")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    mjx_picker.compile_cache_from_environment()  # as the CLI: MJX_PICKER_COMPILE_CACHE=0 turns it off
    info = device_info()
    max_log2 = args.max_log2 if args.max_log2 is not None else (20 if info["platform"] == "cpu" else 22)
    try:
        import flashbax  # noqa: F401

        have_fbx = True
    except ImportError:
        have_fbx = False
        print("flashbax is not installed (pip install 'mjx_picker[bench]'): its column is skipped")
    print(f"device: {info['device_kind']}, versions: {versions()}", flush=True)
    rows = []
    for k in range(args.min_log2, max_log2 + 1, args.log2_step):
        for batch in [int(b) for b in args.batches.split(",")]:
            row = {"capacity": 2 ** k, "batch": batch}
            for label, make in (("ours", ours), ("flashbax", flashbax_tree), ("uniform", uniform_draw)):
                if label == "flashbax" and not have_fbx:
                    continue
                fn, state = make(2 ** k, batch, args.iters)
                seconds, _ = median_time(fn, (state, jax.random.key(0)), args.repeats)
                row[f"{label}_draws_per_s"] = batch * args.iters / seconds
            if args.parts:
                for label, make in (("sample", ours_sample), ("update", ours_update)):
                    fn, state = make(2 ** k, batch, args.iters)
                    seconds, _ = median_time(fn, (state, jax.random.key(0)), args.repeats)
                    row[f"ours_{label}_us_per_round"] = 1e6 * seconds / args.iters
                row["ours_us_per_round"] = 1e6 * batch / row["ours_draws_per_s"]
            if have_fbx:
                row["ours_over_flashbax"] = row["ours_draws_per_s"] / row["flashbax_draws_per_s"]
            rows.append(row)
            ratio = f"{row['ours_over_flashbax']:6.2f}x" if have_fbx else "   n/a"
            fbx_col = f"{row['flashbax_draws_per_s']:12.4g}" if have_fbx else f"{'-':>12s}"
            parts = (f"  per round: {row['ours_us_per_round']:.0f} us = sample {row['ours_sample_us_per_round']:.0f}"
                     f" + update {row['ours_update_us_per_round']:.0f} us alone") if args.parts else ""
            print(f"2^{k:<2d} batch {batch:5d}: ours {row['ours_draws_per_s']:12.4g}/s  flashbax {fbx_col}/s  "
                  f"ours/flashbax {ratio}  uniform {row['uniform_draws_per_s']:12.4g}/s{parts}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"sumtree_{device_slug(info)}{args.suffix}.json"
    path.write_text(json.dumps({
        "benchmark": "sumtree", "device": info, "versions": versions(),
        "settings": {"iters_per_call": args.iters, "repeats": args.repeats,
                     "round": "sample B indices, then update B priorities",
                     "parts": args.parts},
        "rows": rows, "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
