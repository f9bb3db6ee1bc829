"""Benchmark: Adam steps/s of an LSTM over a window, three implementations, one run.

The LSTM update is the slow part of LSTM-SAC. This times one Adam step of a loss on
the last hidden state and the mean over time of an LSTM(H) run over ``(T, B, F)``
windows, for:

- ``flax_rnn``: ``flax.linen.RNN(OptimizedLSTMCell(H))``, both matrix products inside
  the time loop;
- ``ours``: ``mjx_picker.agents.networks.Encoder(H)``, the input projection hoisted
  out of the loop as one ``(T * B, F) x (F, 4H)`` product, only ``h @ W_h`` scanned;
- ``cudnn``: ``jax.experimental.rnn.lstm`` (cuDNN on NVIDIA GPUs; skipped elsewhere);
- ``ours_unroll<k>``: ``ours`` with ``k`` time steps per iteration of the scan's loop
  (``Encoder(H, unroll=k)``, for each ``k`` of ``--unrolls``): the same numbers, fewer
  loop iterations (on a GPU, fewer kernel launches between dependent steps);

and, for scale, the full LSTM-SAC and SAC updates at their presets. Results:
``benchmarks/results/lstm_update_<device>.json``.

    python benchmarks/lstm_update.py                      # T=16, B=256, F=64, H=128
    python benchmarks/lstm_update.py --B 1024 --agent-batch 1024 --unrolls 2,4,16   # the GPU preset's windows
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import mjx_picker  # first: sets the CPU XLA flag before jax starts
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from mjx_picker.agents import LearnerConfig, Transition, make_sac
from mjx_picker.agents.networks import Encoder, zero_carry
from mjx_picker.bench import device_info, device_slug, median_time, versions

RESULTS = Path(__file__).resolve().parent / "results"


def _time(step, state, repeats: int, inner: int) -> float:
    """Steps per second of ``step`` (a jitted scan of ``inner`` steps), median of repeats."""
    return inner / median_time(step, state, repeats)[0]


def _adam_loop(loss, params, inner: int):
    tx = optax.adam(1e-3)

    @jax.jit
    def run(carry):
        def one(c, _):
            p, o = c
            g = jax.grad(loss)(p)
            u, o = tx.update(g, o, p)
            return (optax.apply_updates(p, u), o), None
        return jax.lax.scan(one, carry, None, length=inner)[0]
    return run, (params, tx.init(params))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--T", type=int, default=16)
    parser.add_argument("--B", type=int, default=256)
    parser.add_argument("--F", type=int, default=64)
    parser.add_argument("--H", type=int, default=128)
    parser.add_argument("--unrolls", default="4,16",
                        help="comma-separated unroll values timed beside ours (empty: none)")
    parser.add_argument("--agent-batch", type=int, default=64,
                        help="windows per LSTM-SAC update in the full-update rows (the GPU preset: 1024)")
    parser.add_argument("--inner", type=int, default=50, help="Adam steps per timed call")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    mjx_picker.compile_cache_from_environment()  # as the CLI: MJX_PICKER_COMPILE_CACHE=0 turns it off
    T, B, F, H = args.T, args.B, args.F, args.H
    info = device_info()
    log = lambda msg: print(msg, flush=True)
    log(f"device: {info['device_kind']} ({info['platform']}), versions: {versions()}")
    key = jax.random.PRNGKey(0)
    x = jax.random.normal(key, (T, B, F))
    target = jax.random.normal(jax.random.fold_in(key, 1), (B, H))
    reset = jnp.zeros((T, B), bool)
    rows = []
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"lstm_update_{device_slug(info)}.json"

    rates = {}

    def record(name, rate, note="", vs=()):
        """A row; ``vs``: earlier rows this one's rate is given as a ratio of, in its note."""
        note = ", ".join(([note] if note else []) + [f"{rate / rates[v]:.2f}x {v}" for v in vs])
        rates[name] = rate
        rows.append({"name": name, "adam_steps_per_second": rate, "note": note})
        log(f"{name:<26} {rate:>10.4g} steps/s  {note}")
        # Rewritten after every row, so an interrupted run keeps what it measured.
        path.write_text(json.dumps({"benchmark": "lstm_update", "device": info, "versions": versions(),
                                    "settings": {"T": T, "B": B, "F": F, "H": H, "unrolls": args.unrolls,
                                                 "agent_batch": args.agent_batch, "inner": args.inner,
                                                 "repeats": args.repeats}, "rows": rows,
                                    "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}, indent=2))

    # flax nn.RNN over a batch-major sequence.
    rnn = nn.RNN(nn.OptimizedLSTMCell(H))
    xb = jnp.swapaxes(x, 0, 1)
    p = rnn.init(key, xb)
    loss = lambda p: jnp.mean((rnn.apply(p, xb)[:, -1] - target) ** 2) + jnp.mean(rnn.apply(p, xb) ** 2)
    run, st = _adam_loop(loss, p, args.inner)
    record("flax_rnn", _time(run, st, args.repeats, args.inner))

    p = Encoder(H).init(key, zero_carry(B, H), x, reset, method="sequence")
    unrolls = [1] + [int(u) for u in args.unrolls.split(",") if u.strip()]
    suffix = lambda u: "" if u == 1 else f"_unroll{u}"  # noqa: E731
    for unroll in unrolls:
        enc = Encoder(H, unroll=unroll)

        def loss(p, enc=enc):
            _, h = enc.apply(p, zero_carry(B, H), x, reset, method="sequence")
            return jnp.mean((h[-1] - target) ** 2) + jnp.mean(h ** 2)
        run, st = _adam_loop(loss, p, args.inner)
        record(f"ours{suffix(unroll)}", _time(run, st, args.repeats, args.inner),
               vs=("flax_rnn",) + (("ours",) if unroll > 1 else ()))

    if info["platform"] == "gpu":
        try:
            from jax.experimental import rnn as jrnn
            w = jrnn.init_lstm_weight(key, F, H, 1, False)
            h0 = jnp.zeros((1, B, H))
            lengths = jnp.full((B,), T, jnp.int32)

            def loss(w):
                y, _, _ = jrnn.lstm(xb, h0, h0, w, lengths, input_size=F, hidden_size=H, num_layers=1,
                                    dropout=0.0, bidirectional=False)
                return jnp.mean((y[:, -1] - target) ** 2) + jnp.mean(y ** 2)
            run, st = _adam_loop(loss, w, args.inner)
            record("cudnn", _time(run, st, args.repeats, args.inner), vs=("flax_rnn",))
        except Exception as err:  # noqa: BLE001 - report, keep the other rows
            record("cudnn", float("nan"), f"failed: {type(err).__name__}: {str(err)[:200]}")

    # Full agent updates at the presets' shapes (obs 38, action 6 as citrus_a), the LSTM-SAC
    # one at every unroll too (learner.lstm_unroll).
    agents = [(f"lstm_sac_update{suffix(u)}", LearnerConfig(hidden=(256,), lstm_size=H, sequence_length=T,
                                                            burn_in=T // 4, lstm_unroll=u), args.agent_batch,
               ("lstm_sac_update",) if u > 1 else ()) for u in unrolls if u <= T]
    agents += [("sac_update", LearnerConfig(hidden=(256, 256)), 256, ())]
    for name, cfg, batch, vs in agents:
        agent = make_sac(38, 6, cfg)
        L = cfg.sequence_length
        k = jax.random.PRNGKey(2)
        tr = Transition(obs=jax.random.normal(k, (batch, L, 38)), action=jnp.zeros((batch, L, 6)),
                        reward=jnp.zeros((batch, L)), terminal=jnp.zeros((batch, L)),
                        next_obs=jax.random.normal(k, (batch, L, 38)), first=jnp.zeros((batch, L), bool),
                        carry=jax.tree.map(lambda c: jnp.broadcast_to(c[:, None], (batch, L) + c.shape[1:]),
                                           agent.initial_carry(batch)))
        weights = jnp.ones((batch,))

        @jax.jit
        def run(state):
            return jax.lax.scan(lambda s, kk: (agent.update(s, tr, weights, kk)[0], None), state,
                                jax.random.split(k, args.inner))[0]
        record(name, _time(run, agent.init(k), args.repeats, args.inner), f"batch {batch} x {L} steps", vs)

    log(f"wrote {path}")


if __name__ == "__main__":
    main()
