"""Run learners with Numba disabled (plain Python) and print their tables as JSON.

Used by test_learn.py: ``python _interpreted.py CASES_JSON``; each case is
``[algorithm, settings, system, steps, seed]``.
"""

import json
import os
import sys

os.environ["NUMBA_DISABLE_JIT"] = "1"

import numpy as np

from qgreedyucb import QueueSystem
from qgreedyucb.learn import Run, make_settings

out = []
for algorithm, settings, system, steps, seed in json.loads(sys.argv[1]):
    run = Run(
        QueueSystem(**system).mdp(),
        algorithm,
        make_settings(algorithm, **settings),
        steps=steps,
        seed=seed,
    )
    with np.errstate(over="ignore"):  # uint64 arithmetic of the generator wraps by design
        run.advance()
    st = run.state
    out.append(
        {
            "Q": st["Q"].tolist(),
            "table": st["table"].tolist(),
            "counts": st["counts"].tolist(),
            "scalars": st["scalars"].tolist(),
            "work": [w.tolist() for w in st["work"]],
            "reward_sum": st["reward_sum"],
            "s": st["s"],
            "shadow_sum": st["shadow_sum"],
            "s_shadow": st["s_shadow"],
        }
    )
print(json.dumps(out))
