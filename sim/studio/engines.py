"""Where the generator's shards run: this machine's processes, or a Ray cluster.

A shard is one subject × sequence and its runner (:func:`totalcap.sim.studio.generate.run_shard`) is a
pure function of ``(cfg, shard)``, so every engine writes the same bytes. An engine has one method::

    engine.run(cfg, shards, progress, finished, run_shard=None) -> None

``run_shard(cfg, shard, progress=None) -> record`` is the shard runner, given by the caller
(:func:`totalcap.sim.studio.generate.generate` passes its own); an engine made with ``run=`` uses that
one instead (this module does not import the generator). ``progress(n)`` (or None) is told the frames done; ``finished(shard, err)`` is called once per
shard on the calling thread, after the shard's folder is final (``err=None``) or when the shard
failed for its own reason (``err`` one of :data:`SHARD_ERRORS`: a BVH that cannot be
retargeted, a bad value). Any other exception is a system failure and is raised.

Engines:

- :class:`LocalEngine` (``--engine local``, the default): ``workers`` = 1 runs the shards in
  this process; more runs a pool of spawned processes, each with its own renderer.
- :class:`RayEngine` (``--engine ray``): one Ray task per shard on a running cluster
  (``address``) or on a local Ray instance started for the run (``num_cpus`` CPUs, no
  dashboard, node address 127.0.0.1 asked for; Ray 2.60's servers still listen on every
  interface, behind its token authentication). A task whose worker dies (killed process,
  lost node) is retried by Ray up to ``max_retries`` times; ``OSError`` (a shared file
  system's hiccup) is retried too; a shard's own error is not retried: it is reported and the
  others complete. A task still failing after its retries is reported once the other shards
  are done, and the run then raises (a rerun resumes). Progress is per shard: the driver
  counts a shard's frames when its task completes. Output:

  * ``output='shared'``: tasks write straight into ``cfg.out``, which must be the same folder
    on every node (shared file system); the folder is made absolute on the driver.
  * ``output='driver'``: tasks write into a node-local temporary folder and return the shard's
    files as zlib-compressed bytes; the driver writes them into ``cfg.out`` and renames the
    folder into place (atomic). No shared output folder is needed, but each finished shard
    passes through Ray's object store and the driver's memory once (about a shard's
    compressed size; FFV1 mattes barely compress further), so it suits moderate shards.

  In both modes the inputs (BVH files, ``--rig``) must be readable on every node under the
  path the driver uses (absolute, or relative to the driver's working folder where that
  folder exists on the node), and totalcap must be installed in the workers' Python.
"""
from __future__ import annotations

import logging
import os
import pickle
import shutil
import tempfile
import threading
import zlib
from dataclasses import replace
from pathlib import Path
from typing import Callable

from totalcap.sim.core.errors import UserError

#: Exceptions that mean "this shard cannot be made" (reported, the others go on).
SHARD_ERRORS = (UserError, ValueError, KeyError, RuntimeError)
ENGINES = ("local", "ray")
RAY_OUTPUTS = ("shared", "driver")
RAY_INSTALL_HINT = "pip install 'totalcap[ray]'  (or: pip install 'ray>=2.40')"


def make_engine(name: str = "local", *, workers: int = 1, address: str | None = None,
                output: str | None = None):
    """The engine called ``name`` ('local' or 'ray').

    Args:
        workers: local processes; with 'ray' and no ``address``, the CPUs of the local Ray
            instance started for the run (with an ``address`` the cluster's CPUs decide).
        address: Ray cluster address ('HOST:6379', 'auto', 'ray://HOST:10001'); 'ray' only.
        output: 'shared' (None) or 'driver' (see the module docstring); 'ray' only.
    Raises UserError for an unknown name or option, or when Ray is not installed.
    """
    if workers < 1:
        raise UserError("--workers must be at least 1")
    if name == "local":
        if address is not None or output is not None:
            raise UserError("--ray-address and --ray-output need --engine ray")
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(address=address, num_cpus=workers, output=output or "shared")
    raise UserError(f"--engine: unknown engine {name!r} (choose from {', '.join(ENGINES)})")


# ---------------------------------------------------------------------------
# Local: this process or a process pool
# ---------------------------------------------------------------------------
class LocalEngine:
    """Shards on this machine: in this process (``workers=1``) or ``workers`` spawned processes."""

    def __init__(self, workers: int = 1, run: Callable | None = None):
        self.workers = int(workers)
        self._run = run

    def run(self, cfg, shards, progress, finished, run_shard: Callable | None = None) -> None:
        run = _runner(self._run, run_shard)
        if self.workers <= 1:
            for s in shards:
                try:
                    run(cfg, s, progress=progress)
                except SHARD_ERRORS as e:
                    finished(s, e)
                    continue
                finished(s)
        else:
            _run_pool(cfg, shards, self.workers, progress, finished, run)


def _runner(own: Callable | None, given: Callable | None) -> Callable:
    """The shard runner an engine uses: its own (``run=`` at construction), else the caller's."""
    run = own or given
    if run is None:
        raise TypeError("no shard runner: pass run_shard= (e.g. totalcap.sim.studio.generate.run_shard) "
                        "or make the engine with run=")
    return run


def _pool_worker(run, cfg, shard, queue) -> dict:
    try:
        return run(cfg, shard, progress=(queue.put if queue is not None else None))
    except SHARD_ERRORS as e:
        raise _portable(e) from None


def _portable(e: BaseException) -> BaseException:
    """``e`` if it survives pickling (to travel back to the driver), else a UserError with its
    type and message (e.g. an exception whose ``__init__`` takes other arguments than ``args``)."""
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:  # noqa: BLE001 - any failure to round-trip
        return UserError(f"{type(e).__name__}: {e}")


def _run_pool(cfg, todo, workers, progress, finished, run) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    manager = ctx.Manager()
    queue = manager.Queue() if progress is not None else None
    stop = threading.Event()

    def drain():
        while not stop.is_set():
            try:
                n = queue.get(timeout=0.2)
            except Exception:  # noqa: BLE001 - queue.Empty or a closed manager
                continue
            progress(n)

    th = threading.Thread(target=drain, daemon=True) if queue is not None else None
    if th:
        th.start()
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futs = {ex.submit(_pool_worker, run, cfg, s, queue): s for s in todo}
        for f in as_completed(futs):
            s = futs[f]
            e = f.exception()
            if e is not None and not isinstance(e, SHARD_ERRORS):
                raise e
            finished(s, e)
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        ex.shutdown(wait=True)
    finally:
        stop.set()
        if th:
            th.join(timeout=2)
        try:
            manager.shutdown()
        except Exception:  # noqa: BLE001 - already gone after Ctrl-C
            pass


# ---------------------------------------------------------------------------
# Ray
# ---------------------------------------------------------------------------
def import_ray():
    """``ray``, or a UserError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError(f"--engine ray needs Ray, which is not installed: {RAY_INSTALL_HINT}") from None
    return ray


class RayEngine:
    """One Ray task per shard.

    Args:
        address: a running cluster ('HOST:6379', 'auto', 'ray://HOST:10001'); None = start a
            local Ray instance for the run (no dashboard), unless this process
            already called ``ray.init`` (then that instance is used and left running).
        num_cpus: CPUs of the local instance (ignored with ``address``); each task takes 1 CPU.
        output: 'shared' (tasks write into ``cfg.out`` on a shared file system) or 'driver'
            (tasks return the files, the driver writes them).
        max_retries: Ray's retries of a task whose worker died, or that raised ``OSError``.
        run: the shard function ``run(cfg, shard, progress=None) -> record`` executed by the
            tasks (default: the ``run_shard`` given to :meth:`run`); must be importable or picklable.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None, output: str = "shared",
                 max_retries: int = 3, run: Callable | None = None):
        if output not in RAY_OUTPUTS:
            raise UserError(f"--ray-output: expected one of {', '.join(RAY_OUTPUTS)}, got {output!r}")
        self.ray = import_ray()
        self.address, self.num_cpus, self.output = address, num_cpus, output
        self.max_retries = int(max_retries)
        self._run = run

    def _connect(self) -> bool:
        """Start or join Ray; True when this call started it (so :meth:`run` shuts it down)."""
        ray = self.ray
        if ray.is_initialized():
            return False
        kw = dict(include_dashboard=False, log_to_driver=True, configure_logging=True, logging_level=logging.WARNING)
        if self.address is None:
            ray.init(address="local", num_cpus=self.num_cpus, _node_ip_address="127.0.0.1", **kw)
        else:
            kw.pop("include_dashboard")
            try:
                ray.init(address=self.address, **kw)
            except ConnectionError as e:
                raise UserError(f"--ray-address {self.address}: cannot connect to a Ray cluster ({e}); is it "
                                "running, and, with Ray's token authentication, does this machine have the "
                                "cluster's token (RAY_AUTH_TOKEN or ~/.ray/auth_token)?") from None
        return True

    def run(self, cfg, shards, progress, finished, run_shard: Callable | None = None) -> None:
        ray = self.ray
        shards = list(shards)
        if not shards:
            return
        run = _runner(self._run, run_shard)
        if self.output == "shared":
            cfg = replace(cfg, out=str(Path(cfg.out).resolve()))   # out is not in cfg.digest()
        started = self._connect()
        task = ray.remote(num_cpus=1, max_retries=self.max_retries,
                          retry_exceptions=[OSError])(_ray_shard_task)
        cwd = os.getcwd()
        pending = {task.remote(cfg, s, self.output, cwd, run): s for s in shards}
        failures = []   # system failures after Ray's retries: the others still complete
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    s = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:
                        cause = getattr(e, "cause", None)
                        if isinstance(cause, SHARD_ERRORS):
                            finished(s, cause)
                        else:
                            failures.append((s, e))
                        continue
                    except ray.exceptions.RayError as e:   # worker or node died past max_retries
                        failures.append((s, e))
                        continue
                    if self.output == "driver":
                        _write_shard_files(Path(cfg.out), s, result["files"])
                    else:
                        _remove_stale_tmp(Path(cfg.out), s)
                    if progress is not None:
                        progress(int(result["record"]["frames"]))
                    finished(s)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()
        if failures:
            s, e = failures[0]
            raise RuntimeError(f"{len(failures)} shard(s) failed on the cluster after {self.max_retries} "
                               f"retries ({', '.join(f.key for f, _ in failures)}); rerun the same command to "
                               f"retry them (finished shards are kept). First: {s.key}: {e}") from e


def _ray_shard_task(cfg, shard, output: str, cwd: str, run: Callable) -> dict:
    """The body of one Ray task: run the shard, in ``cwd`` when this node has it (so relative
    inputs resolve as on the driver). 'driver' output: in a node-local temporary folder, and
    return ``{'record', 'files': {name: zlib bytes}}``; 'shared': return ``{'record'}``."""
    import totalcap.sim  # noqa: F401  (MUJOCO_GL before mujoco)

    old = os.getcwd()
    if os.path.isdir(cwd):
        os.chdir(cwd)
    try:
        if output == "shared":
            return {"record": run(cfg, shard)}
        with tempfile.TemporaryDirectory(prefix="totalcap-shard-") as tmp:
            record = run(replace(cfg, out=tmp), shard)
            folder = Path(tmp) / shard.subject / shard.seq
            files = {p.name: zlib.compress(p.read_bytes(), 6) for p in sorted(folder.iterdir()) if p.is_file()}
            return {"record": record, "files": files}
    except SHARD_ERRORS as e:
        raise _portable(e) from None
    finally:
        os.chdir(old)


def _write_shard_files(out: Path, shard, files: dict[str, bytes]) -> None:
    """Write a shard's returned files as ``out/S/seq`` atomically (temporary folder + rename)."""
    final = out / shard.subject / shard.seq
    tmp = out / shard.subject / f".tmp-{shard.seq}-driver-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        for name, blob in files.items():
            p = tmp / name
            p.write_bytes(zlib.decompress(blob))
            os.chmod(p, 0o644)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _remove_stale_tmp(out: Path, shard) -> None:
    """Remove the temporary folders a killed attempt of ``shard`` left (its retry succeeded)."""
    for t in (out / shard.subject).glob(f".tmp-{shard.seq}-*"):
        shutil.rmtree(t, ignore_errors=True)
