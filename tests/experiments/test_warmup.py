"""A parallel run compiles its kernels once in the parent before its workers start (that
the results do not depend on it is ``test_runner``'s jobs test)."""

from __future__ import annotations

from lazyrl.experiments import runner, tasks, warmup


def _plan(tmp_path):
    return runner.prepare("fig3-prioritized-sweeping", out=tmp_path / "run", quick=True)


def test_each_distinct_kind_of_env_and_agent_runs_once_for_a_few_trials(tmp_path, monkeypatch):
    plan = _plan(tmp_path)
    made, steps = [], []
    real = tasks.AgentRun.make

    def spy(self, env, seed):
        agent = real(self, env, seed)
        made.append(self.spec.name)
        learn = agent.learn

        def counted(env, trials, **kw):
            out = learn(env, trials=trials, **kw)
            steps.append(agent.history_[-1]["length"])
            return out

        agent.learn = counted
        return agent

    monkeypatch.setattr(tasks.AgentRun, "make", spy)
    warmup.warm_kernels(plan.tasks)
    learning = [t for t in plan.tasks if getattr(t, "agent", None) is not None]
    distinct = {warmup._key(t) for t in learning}
    # presets that differ only in their budget share their kernels: ps-10, ps-100, ps@3ms
    assert 1 < len(made) == len(distinct) < len({t.agent.spec.name for t in learning})
    assert steps and max(steps) <= warmup.WARM_TRIAL


def test_an_agent_that_fails_is_left_to_its_cell(tmp_path, monkeypatch):
    plan = _plan(tmp_path)

    def broken(self, env, seed):
        raise RuntimeError("no such agent here")

    monkeypatch.setattr(tasks.AgentRun, "make", broken)
    assert warmup.warm_kernels(plan.tasks) >= 0.0


def test_a_parallel_run_warms_first_and_a_serial_one_does_not(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(runner, "warm_kernels", lambda ts: calls.append(len(ts)) or 0.0)
    monkeypatch.setattr(runner, "dispatch", lambda ts, jobs, *a, **k: [])
    from lazyrl.experiments.backends import Backend, open_engine

    for jobs in (2, 1):
        with open_engine(Backend("loky"), jobs) as engine:
            runner._run([object(), object()], engine, False, "x", tmp_path)
    assert calls == [2]

    class Remote:  # a remote cluster's workers compile their own kernels
        local, workers = False, 8

    runner._run([object(), object()], Remote(), False, "x", tmp_path)
    assert calls == [2]
