"""Shared fixtures: one loopback server (vls-p2 on the bundled tabletop policy) and in-process
reference episodes (the actions `run_episode` sends to the env, recorded at `env.step`)."""

from __future__ import annotations

import numpy as np
import pytest

from vls.envs.tabletop.env import TabletopEnv
from vls.evaluation.episode import EpisodeSpec, run_episode
from vls.serve import BackgroundServer, Engine, PolicyServer, ServeConfig
from vls.serve.session import warm_up

POLICY, METHOD = "tabletop-play-diffusion", "vls-p2"  # 2 particles: the full method, fast


def lift_red_views(cameras: tuple[str, ...] = ("front",)) -> tuple:
    """`(obs, info, payload)`: a lift-red layout at seed 0 and its `grounding` payload (the
    RGB-D views a robot sends) from `cameras`."""
    from vls.serve.robot import grounding_payload

    env = TabletopEnv("lift-red")
    obs, info = env.reset(seed=0)
    cams = env.cameras(cameras)
    try:
        return obs, info, grounding_payload(env, cams)
    finally:
        cams.close()
_REFS: dict[tuple, dict] = {}


def reference(task: str, ood: str, seed: int, max_steps: int,
              instruction: str | None = None, keypoints: str = "state") -> dict:
    """run_episode's record plus "actions" [steps, 4], the actions it executed (cached)."""
    key = (task, ood, seed, max_steps, instruction, keypoints)
    if key not in _REFS:
        actions = []
        step = TabletopEnv.step

        def record(self, action):
            actions.append(np.array(action))
            return step(self, action)

        mp = pytest.MonkeyPatch()
        mp.setattr(TabletopEnv, "step", record)
        try:
            rec = run_episode(EpisodeSpec("tabletop", task, ood, seed, METHOD, POLICY,
                                          instruction=instruction, max_steps=max_steps,
                                          keypoints=keypoints), trace=True)
        finally:
            mp.undo()
        rec["actions"] = np.stack(actions)
        _REFS[key] = rec
    return _REFS[key]


@pytest.fixture(scope="session")
def engine() -> Engine:
    engine = Engine.load(ServeConfig(POLICY, method=METHOD))
    warm_up(engine)
    return engine


@pytest.fixture(scope="session")
def server(engine):
    """`(PolicyServer, port)`, shared by the tests of the whole folder."""
    srv = PolicyServer(engine)
    with BackgroundServer(srv) as port:
        yield srv, port


def pytest_configure(config):
    # openpi-client 0.1.2 calls websockets' connect() outside a context manager (websockets 17)
    config.addinivalue_line("filterwarnings",
                            r"ignore:connect\(\) must be used as a context manager")
