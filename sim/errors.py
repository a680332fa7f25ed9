"""The root exception of the ``sim`` package."""


class SimError(Exception):
    """Root exception of the ``sim`` package: bad robot/task names, bad actions, bad layouts."""
