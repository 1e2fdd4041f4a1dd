"""Adapters that let other libraries' training code drive the decision-level environment.

`compat.jaxmarl`: the environment as a JaxMARL `MultiAgentEnv` (needs the `jaxmarl` extra).
The brax `Env` adapter lives beside the environment itself (`env.make_brax_env`).
"""
