"""sim package."""


def _register_gym_envs() -> None:
    """Register `relock/Warehouse-v1` and `relock/Lab-v1` (string entry points, lazy)."""
    try:
        # inside a function: gymnasium is optional for everything but the envs
        from sim.envs import register_envs

        register_envs()
    except ImportError:  # gymnasium not installed: the envs are simply not registered
        pass


_register_gym_envs()
