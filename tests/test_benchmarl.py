"""The BenchMARL task class: specs and a few hundred frames (skipped where benchmarl is absent: it pins torchrl<0.12)."""

import pytest


def test_benchmarl_task_class_specs_and_frames():
    pytest.importorskip("benchmarl", reason="benchmarl is not installed (it pins torchrl<0.12; install it apart)")
    from torchrl.envs.utils import check_env_specs

    from baselines.benchmarl_task import GROUP, FormationTask

    task = FormationTask.from_kwargs(max_steps=50)
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    check_env_specs(env, seed=0)
    assert task.group_map(env) == {GROUP: ["robot_0", "robot_1", "robot_2"]}
    assert task.max_steps(env) == 50 and not task.has_state() and not task.supports_discrete_actions()
    assert "formation_error" in task.info_spec(env)[GROUP, "info"].keys()
    assert (GROUP, "info") not in task.observation_spec(env).keys(include_nested=True)
    frames = env.rollout(150, break_when_any_done=False)
    assert frames.numel() == 300
    with pytest.raises(TypeError, match="bogus"):
        FormationTask.from_kwargs(bogus=1)
