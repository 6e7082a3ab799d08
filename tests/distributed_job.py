"""One process of a two-process ensemble run over jax.distributed (CPU, loopback); see test_ensemble.py."""

import json
import sys

import jax

if __name__ == "__main__":
    port, pid, store = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2, process_id=pid,
                               initialization_timeout=120)
    import ensemble_job  # noqa: E402  (after initialize: rattlejax imports jax.numpy)

    assert jax.process_count() == 2 and jax.process_index() == pid
    with open(f"{store}/out{pid}.json", "w") as f:
        json.dump(ensemble_job.summary(ensemble_job.run(store, 2)), f)
    jax.distributed.shutdown()
