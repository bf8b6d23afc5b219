"""Where a command's episodes run: this machine's cores (``local``) or a Ray cluster (``ray``).

Every command that runs many episodes takes ``--backend local|ray``, ``--address ADDR`` and
``--workers N`` (:func:`exo_gym.cli.options.add_backend_options`) and runs inside
:func:`use_backend`, in the manner of ``joblib.parallel_backend``::

    from exo_gym.sim.backend import make_backend, use_backend

    with use_backend(make_backend("ray", workers=8)) as be:
        ...   # every SimConfig.run_batch without recording now runs as Ray tasks

Same seed, same bytes
    An episode's metrics depend only on its SimConfig, gains and seed: the batch kernel runs
    each episode on its own (``prange`` over episodes), so the batch it ran in, the task, the
    worker and the node do not matter (tests compare the bytes).  Every backend returns
    episodes in index order, and every reduction downstream runs in that order.

Backends
    :class:`LocalBackend` runs :meth:`SimConfig.run_batch` in this process on ``workers``
    numba threads.  :class:`exo_gym.sim.ray_backend.RayBackend` (the ``cluster`` extra) cuts
    a batch into tasks of whole blocks of episodes, each run by the same batch kernel on a Ray
    worker that keeps its compiled kernel warm between tasks.  Nothing imports Ray unless the
    ``ray`` backend is chosen.
"""

from __future__ import annotations

import contextlib
import socket

import numpy as np

from exo_gym.sim.backend_protocol import Backend, _block_gains

__all__ = ["BACKENDS", "Backend", "LocalBackend", "make_backend", "use_backend", "current_backend",
           "parse_address", "check_address", "CONNECT_TIMEOUT_S", "MAX_CONNECT_TIMEOUT_S"]

#: The backends ``--backend`` accepts.
BACKENDS = ("local", "ray")
#: Seconds ``--connect-timeout`` gives a Ray ``--address`` to answer (each of: the TCP connection,
#: the Ray GCS's answer) by default, and at most.
CONNECT_TIMEOUT_S = 10.0
MAX_CONNECT_TIMEOUT_S = 300.0

_CURRENT: list[Backend] = []


class LocalBackend(Backend):
    """This process, on ``workers`` numba threads (default: all of numba's).

    Parameters
    ----------
    workers : int, optional
        Threads of the batch kernel, in ``[1, NUMBA_NUM_THREADS]``.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        import numba

        most = numba.config.NUMBA_NUM_THREADS
        if workers is None:
            workers = numba.get_num_threads()
        bad = isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
        if bad or not 1 <= workers <= most:
            raise ValueError(f"--workers must be an integer in [1, {most}] (NUMBA_NUM_THREADS) for the local "
                             f"backend, got {workers!r}")
        self.workers = int(workers)
        self._previous = numba.get_num_threads()
        numba.set_num_threads(self.workers)

    def map_batches(self, cfg, gains, seeds, block):
        seeds = list(seeds)
        for start in range(0, len(seeds), max(1, int(block))):
            stop = min(len(seeds), start + max(1, int(block)))
            yield start, cfg.run_batch(_block_gains(gains, start, stop), seeds[start:stop]).metrics

    def close(self) -> None:
        import numba

        numba.set_num_threads(self._previous)


def parse_address(address) -> tuple[str, int] | None:
    """``(host, port)`` of a Ray ``--address`` (``host:port``, ``[v6]:port``), None for ``"auto"``
    (the cluster ``ray start`` recorded on this machine); a ValueError naming ``--address``
    otherwise.  No network: :func:`check_address` connects."""
    text = str(address).strip() if address is not None else ""
    if not text:
        raise ValueError("--address is empty: give host:port of a Ray cluster's head node (ray start "
                         "--head prints it), or leave --address out to start Ray on this machine")
    if text == "auto":
        return None
    if "://" in text:
        raise ValueError(f"--address must be host:port of a cluster's head node (ray start --head "
                         f"prints it), got {address!r}; run the command on a node of the cluster "
                         f"instead of through Ray Client")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--address must be host:port (e.g. 10.0.0.5:6379), got {address!r}")
    if not 1 <= int(port) <= 65535:
        raise ValueError(f"--address {text}: the port of host:port must be in 1..65535, got {int(port)}")
    return host, int(port)


def _gcs_answers(host: str, port: int, timeout: float) -> str | None:
    """None if a Ray GCS answers at host:port within ``timeout`` s (one GetClusterId call, what
    ``ray.init`` asks first), else why not."""
    try:
        import grpc
        from ray.core.generated import gcs_service_pb2, gcs_service_pb2_grpc
    except ImportError:
        raise ValueError("--address needs Ray: pip install 'exo-gym[cluster]'") from None
    target = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    try:   # Ray's own channel: TLS (RAY_USE_TLS) and token authentication as ray.init has them
        from ray._private.grpc_utils import init_grpc_channel
        channel = init_grpc_channel(target)
    except Exception:                                  # another Ray version: a plain channel
        channel = grpc.insecure_channel(target)
    try:
        stub = gcs_service_pb2_grpc.NodeInfoGcsServiceStub(channel)
        stub.GetClusterId(gcs_service_pb2.GetClusterIdRequest(), timeout=timeout)
    except grpc.RpcError as exc:
        code = exc.code() if callable(getattr(exc, "code", None)) else None
        if code in (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED):
            return None                                # a Ray GCS that wants a token
        if code == grpc.StatusCode.DEADLINE_EXCEEDED:
            return f"no Ray answer within {timeout:g} s (--connect-timeout)"
        return f"it does not answer as Ray ({getattr(code, 'name', code)})"
    finally:
        channel.close()
    return None


def check_address(address, timeout: float = CONNECT_TIMEOUT_S) -> str:
    """``address`` (stripped) if a Ray cluster answers there, checked within about ``timeout``
    seconds twice over (the TCP connection, then the GCS's answer); else a one-line ValueError
    naming ``--address`` -- ``ray.init`` itself retries for minutes.  Every command with
    ``--address`` calls it before it makes any folder (:func:`exo_gym.cli.options.check_backend_args`),
    and so does the ``ray`` backend and ``exo-gym sweep``."""
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not (
            0 < timeout <= MAX_CONNECT_TIMEOUT_S):
        raise ValueError(f"--connect-timeout must be in (0, {MAX_CONNECT_TIMEOUT_S:g}] seconds, "
                         f"got {timeout!r}")
    where = parse_address(address)
    text = str(address).strip()
    if where is None:
        where = _auto_address()
        if where is None:
            return text          # a Ray without the lookup: ray.init("auto") says it
        text = f"auto ({where[0]}:{where[1]})"
    host, port = where
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError:
        raise ValueError(f"--address {text}: host {host!r} not found") from None
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        reason = exc.strerror or ("timed out" if isinstance(exc, TimeoutError) else type(exc).__name__)
        raise ValueError(f"--address {text}: no Ray cluster answers there ({reason}); start one "
                         f"with `ray start --head --port {port}` or check the host and port") from None
    why = _gcs_answers(host, port, timeout)
    if why is not None:
        raise ValueError(f"--address {text}: something listens there but it is not a Ray cluster's "
                         f"head node: {why}")
    return "auto" if text.startswith("auto") else text


def _auto_address() -> tuple[str, int] | None:
    """``(host, port)`` that ``--address auto`` names (``RAY_ADDRESS``, else the cluster ``ray
    start`` recorded on this machine), looked up as ``ray.init("auto")`` does; a ValueError naming
    ``--address`` if there is none; None if this Ray has no such lookup."""
    try:
        from ray._private.services import get_ray_address_from_environment
    except ImportError:
        return None
    try:
        found = get_ray_address_from_environment("auto", None)
    except Exception as exc:           # ConnectionError: no Ray running here
        from exo_gym.io import first_line

        raise ValueError(f"--address auto: no Ray cluster on this machine to join ({first_line(exc)}); "
                         "start one with `ray start --head` or give host:port") from None
    if not found or found == "auto":
        raise ValueError("--address auto: no Ray cluster on this machine to join; start one with "
                         "`ray start --head` or give host:port")
    where = parse_address(found)
    return None if where is None else where


def make_backend(name: str = "local", address: str | None = None, workers: int | None = None,
                 **options) -> Backend:
    """The backend ``--backend name`` names.

    Parameters
    ----------
    name : {"local", "ray"}
    address : str, optional
        A running Ray cluster to join (``ray start --head`` prints it); without it ``ray``
        starts a cluster on this machine.  Only for ``ray``.
    workers : int, optional
        Episodes at once: numba threads locally, concurrent one-CPU tasks on Ray (default:
        the cluster's CPUs).
    connect_timeout : float, optional
        Seconds ``address`` has to answer (:func:`check_address`); only for ``ray``.
    **options
        Further options of the Ray backend (:class:`~exo_gym.sim.ray_backend.RayBackend`).
    """
    if name not in BACKENDS:
        raise ValueError(f"--backend must be one of {list(BACKENDS)}, got {name!r}")
    if name == "local":
        if address is not None:
            raise ValueError("--address needs --backend ray")
        if options.get("connect_timeout") is not None:
            raise ValueError("--connect-timeout needs --backend ray and --address")
        return LocalBackend(workers)
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'exo-gym[cluster]'") from None
    from exo_gym.sim.ray_backend import RayBackend

    return RayBackend(address=address, workers=workers, **options)


def current_backend() -> Backend | None:
    """The backend of the innermost :func:`use_backend`, or None."""
    return _CURRENT[-1] if _CURRENT else None


@contextlib.contextmanager
def use_backend(backend: Backend):
    """Run every unrecorded :meth:`SimConfig.run_batch` inside the block on ``backend``, and close
    it at the end."""
    _CURRENT.append(backend)
    try:
        yield backend
    finally:
        _CURRENT.pop()
        backend.close()
