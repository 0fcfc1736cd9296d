"""vcskill: fast, safe learning of variable-compliance robotic assembly skills.

``import vcskill`` registers the Gymnasium envs ``vcskill/PegInHole2D-v0`` (the paper's planar task),
``vcskill/PegInHole3D-v0`` (a square peg, six DOFs) and ``vcskill/RoundPegInHole3D-v0`` (a round peg).
"""

from vcskill.task import TaskConfig

__version__ = "0.1.0"
__all__ = ["TaskConfig", "__version__"]


def _register() -> None:
    import gymnasium

    if "vcskill/PegInHole2D-v0" not in gymnasium.registry:
        # vcskill.registration:make_env builds the simulator or, with robot=URL, the remote env
        gymnasium.register(id="vcskill/PegInHole2D-v0", entry_point="vcskill.registration:make_env",
                           max_episode_steps=None)  # the env truncates at TaskConfig.max_steps itself
    for env_id in ("vcskill/PegInHole3D-v0", "vcskill/RoundPegInHole3D-v0"):  # registration.ENV_IDS
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="vcskill.registration:make_env", max_episode_steps=None,
                               kwargs={"env_id": env_id})


_register()
