"""Ray's GPU path of the executor on a local Ray instance that declares one (logical) GPU: the
training units that ask for a GPU get one, each declared with its CPUs, and the others none. No
physical GPU is needed: Ray schedules by the declared resource and tells each task its GPU ids."""

import pytest

from gen.executor import Executor, ExecutorSpec


@pytest.fixture(scope="module")
def ray_with_a_gpu():
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, num_gpus=1, include_dashboard=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_training_units_get_the_gpu_the_others_none(ray_with_a_gpu):
    def unit(u):  # defined here, so Ray ships it by value
        import ray

        return u, [int(g) for g in ray.get_gpu_ids()], ray.get_runtime_context().get_assigned_resources()

    with Executor(ExecutorSpec("ray", workers=2), torch=True) as ex:
        out = ex.map(unit, [0, 1, 2, 3], gpu=lambda u: u % 2 == 0)  # the even units train
    assert [u for u, _, _ in out] == [0, 1, 2, 3]
    for u, gpus, res in out:
        if u % 2 == 0:
            assert gpus == [0] and res.get("GPU") == 1.0 and res.get("CPU", 0) >= 1
        else:
            assert gpus == [] and "GPU" not in res and res.get("CPU", 0) >= 1
    with Executor(ExecutorSpec("ray", workers=2), torch=False) as ex:  # SUMO units never ask for one
        assert all(g == [] for _, g, _ in ex.map(unit, [0, 2], gpu=lambda u: True))
