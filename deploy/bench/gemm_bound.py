"""The matrix products of one DDPG update alone: a lower bound on its time in libtorch.

One update of the paper's networks (3 x 256 units, batch 128) multiplies 28 matrices: the target
actor and target critic forward, the critic's forward, its weight gradients and the input
gradients of its two upper layers, the actor's forward, the critic's forward and input
gradients on (s, mu(s)), the actor's weight gradients and upper input gradients. This times
those 28 products (`torch.mm(..., out=)`, operands made once) and prints how many such sets run
per second on one thread: what an update could reach if everything but sgemm were free.

    .venv/bin/python deploy/bench/gemm_bound.py [--obs 26 --act 6] [--seconds 2] [--rounds 5]
"""
import argparse
import json
import statistics
import time

import torch


def shapes(batch, hidden, obs, act):
    """(m, k, n) of every product: x[m, k] @ w[k, n]."""
    actor = [(obs, hidden), (hidden, hidden), (hidden, act)]
    critic = [(obs + act, hidden), (hidden, hidden), (hidden, 1)]
    forward = lambda net: [(batch, i, o) for i, o in net]
    weight_grads = lambda net: [(o, batch, i) for i, o in net]
    input_grads = lambda net, layers: [(batch, o, i) for i, o in net][-layers:]
    return (forward(actor) + forward(critic)                                   # targets
            + forward(critic) + weight_grads(critic) + input_grads(critic, 2)  # critic step
            + forward(actor) + forward(critic) + input_grads(critic, 3)        # actor step
            + weight_grads(actor) + input_grads(actor, 2))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--obs", type=int, default=26)
    p.add_argument("--act", type=int, default=6)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--rounds", type=int, default=5)
    a = p.parse_args()
    torch.set_num_threads(1)
    products = shapes(128, 256, a.obs, a.act)
    operands = [(torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)) for m, k, n in products]

    def one_update():
        for x, w, out in operands:
            torch.mm(x, w, out=out)

    for _ in range(50):
        one_update()
    rates = []
    for _ in range(a.rounds):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < a.seconds:
            one_update()
            n += 1
        rates.append(n / (time.perf_counter() - t0))
    mflop = sum(2 * m * k * n for m, k, n in products) / 1e6
    print(json.dumps({"products": len(products), "mflop": round(mflop, 1), "obs": a.obs, "act": a.act,
                      "gemm_only_updates_per_s": round(statistics.median(rates), 1)}))


if __name__ == "__main__":
    main()
