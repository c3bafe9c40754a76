"""The checkerboard task and its learners, in plain numpy (no MuJoCo, no hardware)."""

from gymnasium.envs.registration import register, registry

# Registered here, by entry-point string, so `gymnasium.make("minarm/Checkerboard-v0")`
# (config A with no arguments) works after `import learning` without importing the
# environment module itself; `gymnasium.make("learning:minarm/Checkerboard-v0")` imports it.
if "minarm/Checkerboard-v0" not in registry:
    register(id="minarm/Checkerboard-v0", entry_point="learning.gym_env:CheckerboardEnv")
