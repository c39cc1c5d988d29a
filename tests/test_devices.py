"""Seeds spread over devices (runner.place_seeds): two forced CPU devices give the same runs as
one, to 1e-5, and really hold the parameters on both. Each side runs in its own process,
since the device count is fixed when JAX starts."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

# One worker runs both tests, so that the module's fixture (two subprocess runs) runs once.
pytestmark = pytest.mark.xdist_group("devices")

SCRIPT = r'''
import json, sys
import jax
if not hasattr(jax.config, "jax_num_cpu_devices"):
    print("SKIP: this JAX cannot force CPU devices (jax_num_cpu_devices)"); sys.exit(0)
jax.config.update("jax_num_cpu_devices", int(sys.argv[1]))
jax.config.update("jax_default_matmul_precision", "highest")   # no TF32 where a GPU would use it
import numpy as np
from minicrl import icrl, ppo, runner

small = dict(num_envs=8, unroll_length=8, num_epochs=20, eval_envs=8, eval_every=10, verbose=False)
out = {"devices": len(jax.local_devices())}
# 4 seeds: two per device, so both the split over devices and the vmap within one are tried;
# smax:tiny (a marine against a zergling) adds action masks and episodes of varied length.
keys = jax.random.split(jax.random.PRNGKey(3), 4)
config = icrl.Config(env="smax:tiny", min_replay=8, updates_per_epoch=2, batch_size=32, **small)
params, metrics = icrl.train_seeds(config, keys)
leaves = jax.tree.leaves(params)
out["icrl smax:tiny 4"] = {
    "leaves": [np.asarray(x).tolist() for x in leaves[:3]] + [np.asarray(leaves[-1]).tolist()],
    "critic_loss": np.asarray(metrics["critic_loss"]).tolist(),
    "placed_on": sorted({len(x.sharding.device_set) for x in leaves})}
params, _ = ppo.train_seeds(ppo.Config(env="grid:switches", **{**small, "num_epochs": 1}), keys[:2])
out["ppo placed_on"] = sorted({len(x.sharding.device_set) for x in jax.tree.leaves(params)})
runner.place_seeds(jax.random.split(jax.random.PRNGKey(3), 3))   # 3 seeds on 2 devices: falls back
print(json.dumps(out))
'''


def run_on(devices):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    result = subprocess.run([sys.executable, "-c", SCRIPT, str(devices)], capture_output=True, text=True,
                            timeout=900, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    if result.stdout.startswith("SKIP"):
        pytest.skip(result.stdout.strip())
    lines = result.stdout.strip().splitlines()
    return json.loads(lines[-1]), "\n".join(lines[:-1])


@pytest.fixture(scope="module")
def one_and_two():
    return run_on(1), run_on(2)


def test_two_devices_train_the_same_seeds_as_one(one_and_two):
    (one, _), (two, _) = one_and_two
    assert one["devices"] == 1 and two["devices"] == 2
    for run in [k for k in one if k.startswith("icrl ")]:
        for a, b in zip(one[run]["leaves"], two[run]["leaves"]):
            np.testing.assert_allclose(a, b, atol=1e-5, err_msg=run)
        np.testing.assert_allclose(one[run]["critic_loss"], two[run]["critic_loss"], atol=1e-5, err_msg=run)


def test_parameters_live_on_both_devices(one_and_two):
    (one, _), (two, message) = one_and_two
    runs = [k for k in one if k.startswith("icrl ")]
    assert all(one[run]["placed_on"] == [1] for run in runs) and one["ppo placed_on"] == [1]
    assert all(two[run]["placed_on"] == [2] for run in runs) and two["ppo placed_on"] == [2], two
    assert "3 seeds do not divide evenly over 2 devices" in message
