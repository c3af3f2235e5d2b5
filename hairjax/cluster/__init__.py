"""Experiment renders and the tiles of one large render as tasks on dask.distributed.

``--cluster local:N`` starts a ``LocalCluster`` of N single-threaded worker processes on this
machine, ``--cluster tcp://HOST:PORT`` joins a running scheduler (``session``). The experiment
runner's renders that miss the render cache become one task each (``experiments``), a single
render's pixels become tile tasks (``tiles``); both run ``renderer.driver.render`` on the
workers (``worker``) and come back to this process, which writes the cache and the outputs.

dask is an optional extra (``pip install -e ".[cluster]"``) imported only here, and only when
a ``--cluster`` is given.
"""

from hairjax.cluster.session import ClusterError, Session, open_session, parse_address

__all__ = ["ClusterError", "Session", "open_session", "parse_address"]
