"""Where curio's independent jobs run: the local process pool, or a Ray cluster.

An :class:`Engine` maps a picklable top-level function over a list of items
and yields ``(index, result)`` as the jobs finish, in any order; the caller
puts the results back in order, so a result never depends on where or in
which order its jobs ran. Two engines:

- ``"local"`` (:class:`LocalEngine`, the default): curio's process pool
  (:func:`curio._parallel.imap_unordered`) on this machine.
- ``"ray"`` (:class:`RayEngine`, the optional extra ``curio[ray]``): one Ray
  task per item. With an address it connects to that cluster; without one it
  starts a local Ray instance for the engine's lifetime (and stops it on
  :meth:`Engine.close`). A task whose worker process or node dies is retried
  by Ray (``max_retries``) on any node still alive (tasks are never pinned
  to a node), so a job must be a pure function of its item or resume from
  its own checkpoints (as a curiosity loop does from its run folder).

The jobs of dataset collection are chunks of pushes (``collect_pushes(...,
engine=...)``); the curiosity loops of a sweep are (seed, method) jobs.

Examples:
    >>> with make_engine("local", workers=1) as engine:
    ...     sorted(engine.map_unordered(abs, [-2, 3]))
    [(0, 2), (1, 3)]
"""

from __future__ import annotations

import abc
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Literal

from curio._checks import is_int
from curio._parallel import imap_unordered

__all__ = ["Engine", "LocalEngine", "RayEngine", "make_engine", "ray_available"]

log = logging.getLogger("curio")

EngineKind = Literal["local", "ray"]


def ray_available() -> bool:
    """Whether Ray can be imported (the ``curio[ray]`` extra is installed)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class Engine(abc.ABC):
    """Runs independent jobs; yields ``(index, result)`` as they finish."""

    kind: str = ""

    @property
    @abc.abstractmethod
    def workers(self) -> int:
        """How many jobs run at once (the cores or the cluster's CPUs)."""

    @abc.abstractmethod
    def map_unordered(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        *,
        initializer: Callable[..., None] | None = None,
        initargs: tuple = (),
    ) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(items[index]))`` as the jobs finish.

        ``initializer(*initargs)`` runs once in each worker process before its
        first job. ``fn``, the items and the results must be picklable.
        """

    def close(self) -> None:
        """Release what the engine started (idempotent)."""

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalEngine(Engine):
    """curio's process pool on this machine (``forkserver`` workers that die with the parent).

    Args:
        workers: processes (default: all cores); 1 runs the jobs in this process.
    """

    kind = "local"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and (not is_int(workers) or workers < 1):
            raise ValueError(f"workers must be a positive integer or None (all cores), got {workers!r}")
        self._workers = workers or os.cpu_count() or 1

    @property
    def workers(self) -> int:
        return self._workers

    def map_unordered(self, fn, items, *, initializer=None, initargs=()):
        n = min(self._workers, max(1, len(items)))
        yield from imap_unordered(fn, items, n, initializer=initializer, initargs=initargs)


# ---------------------------------------------------------------------------- Ray
_RAY_INITIALIZED: set = set()  # (initializer, initargs) already run in this worker process


def _ray_job(fn: Callable[[Any], Any], initializer: Callable[..., None] | None, initargs: tuple, item: Any) -> Any:
    """The body of every Ray task: the worker's initializer once, then the job."""
    if initializer is not None:
        key = (initializer.__module__, initializer.__qualname__, repr(initargs))
        if key not in _RAY_INITIALIZED:
            initializer(*initargs)
            _RAY_INITIALIZED.add(key)
    return fn(item)


class RayEngine(Engine):
    """One Ray task per job, on a Ray cluster.

    Args:
        address: the cluster to connect to (``"HOST:PORT"`` of a head started
            by ``ray start --head``, or ``"auto"``); ``None`` starts a local Ray
            instance (stopped again by :meth:`close`). If this process is
            already connected to Ray, that connection is used and left open;
            an address that names another cluster is then refused (ValueError).
        num_cpus: CPUs of the local instance (``None``: all cores); ignored
            with an address.
        cpus_per_job: CPUs each task reserves.
        max_retries: how many times Ray reruns a task whose worker or node died
            (an exception the job raises is never retried: it reaches the caller).
        runtime_env: Ray's ``runtime_env`` for the connection (e.g. to ship
            code to a cluster that lacks it).

    Ray's own conventions apply: recent Ray enables token authentication by
    default, so a cluster started with ``ray start`` needs its token on every
    node and on this driver (``RAY_AUTH_TOKEN_PATH``, or ``~/.ray/auth_token``,
    where a local instance writes a new one), and a local instance keeps its
    logs under ``/tmp/ray``. Worker processes import curio from their own
    environment: start the nodes with the same curio installed (or pass
    ``runtime_env``).

    A node that dies (its raylet and workers killed, its machine gone) takes
    its running tasks with it. The driver resubmits each of them as soon as it
    learns the task's worker is gone: at once when the connection to the
    worker breaks (its processes killed, as the tests do), else when the
    head's health checks give the node up (with Ray's defaults 5 missed checks
    3 s apart, each allowed 10 s). The tasks carry no node affinity (the
    ``"DEFAULT"`` scheduling strategy), so a retry runs wherever a CPU is
    free, the head included, and never waits for a node that is gone; a
    result that lived only in the dead node's object store is rebuilt by
    rerunning its task (Ray's lineage reconstruction, within the same
    ``max_retries``). A local instance (no address) starts Ray's head
    processes without the dashboard UI (``include_dashboard=False``; Ray still
    runs its small API server, monitor, log monitor and node agents) and, as
    every Ray node does, one idle worker per CPU.

    Raises:
        ImportError: Ray is not installed (``pip install 'curio[ray]'``).
        ConnectionError: nothing answers at ``address`` within 10 s (Ray itself would retry for minutes).
        ValueError: a malformed ``address``, or one that names another cluster than the one this process is
            connected to.
    """

    kind = "ray"

    def __init__(
        self,
        address: str | None = None,
        *,
        num_cpus: int | None = None,
        cpus_per_job: float = 1.0,
        max_retries: int = 3,
        runtime_env: dict | None = None,
    ) -> None:
        if address is not None and (not isinstance(address, str) or not address):
            raise ValueError(f"address must be 'HOST:PORT', 'auto' or None (start a local Ray), got {address!r}")
        if num_cpus is not None and (not is_int(num_cpus) or num_cpus < 1):
            raise ValueError(f"num_cpus must be a positive integer or None, got {num_cpus!r}")
        if not (isinstance(cpus_per_job, (int, float)) and not isinstance(cpus_per_job, bool) and cpus_per_job > 0):
            raise ValueError(f"cpus_per_job must be a positive number, got {cpus_per_job!r}")
        if not is_int(max_retries) or max_retries < 0:
            raise ValueError(f"max_retries must be a non-negative integer, got {max_retries!r}")
        try:
            import ray
        except ImportError as e:
            raise ImportError("engine='ray' needs Ray: install the extra with pip install 'curio[ray]'") from e
        self._ray = ray
        self.cpus_per_job, self.max_retries = float(cpus_per_job), max_retries
        self._owns = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING,
                                      "log_to_driver": False}
            if runtime_env is not None:
                kwargs["runtime_env"] = runtime_env
            if address is None:
                kwargs["num_cpus"] = num_cpus or os.cpu_count() or 1
            else:
                kwargs.pop("include_dashboard")
                if address != "auto":
                    _check_reachable(address)  # Ray itself retries an unreachable head for minutes
            ray.init(address=address, **kwargs)
            self._owns = True
            log.info("connected to Ray at %s", address or "a new local instance")
        elif address is not None and address != "auto" and not address.startswith("ray://"):
            current = ray.get_runtime_context().gcs_address
            if not _same_cluster(address, current, ray.util.get_node_ip_address()):
                raise ValueError(f"address={address!r}: this process is already connected to the Ray cluster at "
                                 f"{current!r}; give that address, 'auto' or None to use it, or shut Ray down first")
        # No node affinity ("DEFAULT": the local node first, else any node with free CPUs), so a retry after a node
        # died runs on a live one; retry_exceptions=False: only lost workers/nodes are retried, never a job's error.
        self._remote = ray.remote(_ray_job).options(num_cpus=self.cpus_per_job, max_retries=self.max_retries,
                                                     retry_exceptions=False, scheduling_strategy="DEFAULT")
        self._closed = False

    @property
    def workers(self) -> int:
        cpus = self._ray.cluster_resources().get("CPU", 1.0)
        return max(1, int(cpus // self.cpus_per_job))

    def map_unordered(self, fn, items, *, initializer=None, initargs=()):
        if self._closed:
            raise RuntimeError("this RayEngine is closed")
        ray = self._ray
        fn_ref = ray.put(fn)
        refs = {self._remote.remote(fn_ref, initializer, initargs, item): i for i, item in enumerate(items)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield refs[ref], ray.get(ref)
        finally:
            for ref in pending:  # an error or a caller that stopped early: cancel the rest
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._owns and self._ray.is_initialized():
                self._ray.shutdown()


def _check_reachable(address: str, timeout: float = 10.0) -> None:
    """Raise ``ConnectionError`` unless a TCP connection to ``address`` (``[ray://]HOST:PORT``) opens within ``timeout`` s."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"address must be 'HOST:PORT', 'ray://HOST:PORT', 'auto' or None, got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise ConnectionError(f"address={address!r}: no Ray head answers there ({type(e).__name__}: {e})") from None


def _same_cluster(a: str, b: str, node_ip: str | None = None) -> bool:
    """Whether two ``HOST:PORT`` addresses name the same Ray head: the same port, and hosts that resolve to the same
    address or are both this machine (a loopback address, this host's name or address, or ``node_ip``: the address
    Ray gives this node)."""
    import socket

    def split(address: str) -> tuple[str, str]:
        host, _, port = address.rpartition(":")
        try:
            host = socket.gethostbyname(host.strip("[]"))
        except (OSError, UnicodeError):
            pass
        return host, port

    (ha, pa), (hb, pb) = split(a), split(b)
    if pa != pb:
        return False
    try:
        here = {socket.gethostbyname(socket.gethostname())}
    except OSError:
        here = set()
    if node_ip:
        here.add(node_ip)
    local = lambda h: h.startswith("127.") or h in here  # noqa: E731
    return ha == hb or (local(ha) and local(hb))


def make_engine(kind: EngineKind | Engine = "local", *, address: str | None = None, workers: int | None = None) -> Engine:
    """The engine of ``kind``: ``"local"`` (process pool of ``workers``) or ``"ray"`` (at ``address``).

    An :class:`Engine` passed as ``kind`` is returned as it is.

    Examples:
        >>> make_engine("local", workers=2).workers
        2
    """
    if isinstance(kind, Engine):
        return kind
    if kind == "local":
        if address is not None:
            raise ValueError("address is only for engine 'ray'")
        return LocalEngine(workers)
    if kind == "ray":
        return RayEngine(address, num_cpus=workers)
    raise ValueError(f"engine must be 'local', 'ray' or an Engine, got {kind!r}")
