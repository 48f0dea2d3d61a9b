"""A client of NovaFlow's generator server (``lhy0807/NovaFlow``, ``server/ray_pipeline_server.py``).

The protocol, as the server's own client speaks it: ZeroMQ REQ/REP on ``tcp://HOST:PORT``
(5555 by default); every message is a pickled dict. Requests:

- ``{'type': 'pipeline', 'wan_prompt', 'sam_prompt', 'first_frame' (base64 PNG), 'last_frame'?,
  'seed', 'use_veo', 'mode', 'config_file_content'?}`` -> ``{'status': 'queued', 'job_id'}``
  (or ``{'status': 'error', 'error'}``);
- ``{'type': 'status', 'job_id'}`` -> ``{'job_id', 'status': pending|running|completed|failed,
  'error'?, 'result'?}``; a completed job's ``result`` is ``{'status': 'success'|'error',
  'outputs': {name: base64 str, name + '_filename': file name}, 'error'?}``.

A reply is untrusted bytes: it is unpickled by :func:`plain_loads`, which admits only plain
containers, str, bytes, numbers, bool and None (a pickle naming any class or function, e.g.
one whose ``__reduce__`` calls ``os.system``, is refused before anything is called). Every
failure is a :class:`NovaFlowError`: the run's failure class is then ``video``.
"""

from __future__ import annotations

import io
import pickle
import time
from dataclasses import dataclass
from typing import Iterator

JOB_STATES = ("pending", "running", "completed", "failed")
# Plain values that pickle protocol 3 and later still build by calling a builtin (sets before
# protocol 4; complex numbers always). Bytes need a codec call before protocol 3: refused.
_PLAIN_GLOBALS = {("builtins", "set"): set, ("builtins", "frozenset"): frozenset, ("builtins", "complex"): complex}


class NovaFlowError(RuntimeError):
    """The NovaFlow server could not give a usable video result (failure class ``video``)."""


class NovaFlowTimeout(NovaFlowError):
    """No reply in time, or a job still unfinished at the deadline."""


class NovaFlowServerError(NovaFlowError):
    """The server answered with an error (a refused request, an unknown job)."""


class NovaFlowProtocolError(NovaFlowError):
    """A reply that is not what the protocol says (not a dict, an unknown job state)."""


class UnsafePickleError(NovaFlowProtocolError):
    """A reply pickle that refers to a class or function: refused unread."""


class NovaFlowJobFailed(NovaFlowError):
    """A job the server reports failed, or completed with an error result."""


class NovaFlowOutputError(NovaFlowError):
    """A completed job whose outputs are missing or malformed."""


class _PlainUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _PLAIN_GLOBALS:
            return _PLAIN_GLOBALS[module, name]
        raise UnsafePickleError(f"the reply refers to {module}.{name}; only plain containers, strings, "
                                "bytes, numbers, bool and None are accepted")

    def persistent_load(self, pid):
        raise UnsafePickleError("the reply refers to a persistent object; refused")


def plain_loads(data: bytes):
    """Unpickle ``data`` if it holds only plain values; UnsafePickleError otherwise."""
    try:
        return _PlainUnpickler(io.BytesIO(data)).load()
    except UnsafePickleError:
        raise
    except Exception as err:  # truncated or garbled bytes: pickle raises many kinds
        raise NovaFlowProtocolError(f"the reply is not a readable pickle ({type(err).__name__}: {err})") from None


@dataclass(frozen=True)
class JobOutcome:
    """A finished job: its ``outputs`` dict, or the ``error`` that ended it."""

    job_id: str
    outputs: dict | None = None
    error: NovaFlowError | None = None


class NovaFlowClient:
    """REQ socket to the server at ``tcp://host:port``.

    request_timeout: seconds to wait for one reply; a REQ socket that timed out is replaced
    (ZeroMQ's REQ cannot send again before it has received).
    """

    def __init__(self, host: str = "localhost", port: int = 5555, *, request_timeout: float = 30.0) -> None:
        import zmq

        self.endpoint = f"tcp://{host}:{int(port)}"
        self.request_timeout = float(request_timeout)
        self._zmq = zmq
        self._context = zmq.Context()
        self._socket = None

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close(linger=0)
            self._socket = None
        self._context.term()

    def __enter__(self) -> "NovaFlowClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def request(self, message: dict) -> dict:
        """Send one request dict; return the reply dict."""
        zmq = self._zmq
        if self._socket is None:
            self._socket = self._context.socket(zmq.REQ)
            self._socket.setsockopt(zmq.LINGER, 0)
            self._socket.connect(self.endpoint)
        self._socket.send(pickle.dumps(message, protocol=4))
        if not self._socket.poll(int(self.request_timeout * 1000), zmq.POLLIN):
            self._socket.close(linger=0)
            self._socket = None
            raise NovaFlowTimeout(f"{self.endpoint}: no reply to a {message.get('type')!r} request within "
                                  f"{self.request_timeout:g} s (is the server running?)")
        reply = plain_loads(self._socket.recv())
        if not isinstance(reply, dict):
            raise NovaFlowProtocolError(f"{self.endpoint}: the reply is a {type(reply).__name__}, expected a dict")
        return reply

    def submit(self, first_frame_b64: str, *, wan_prompt: str, sam_prompt: str, seed: int,
               use_veo: bool = False, mode: str = "full", last_frame_b64: str | None = None,
               config_file_content: str | None = None) -> str:
        """Queue one pipeline job; returns its job id."""
        message = {"type": "pipeline", "wan_prompt": wan_prompt, "sam_prompt": sam_prompt, "seed": int(seed),
                   "use_veo": bool(use_veo), "first_frame": first_frame_b64, "mode": mode}
        if last_frame_b64 is not None:
            message["last_frame"] = last_frame_b64
        if config_file_content is not None:
            message["config_file_content"] = config_file_content
        reply = self.request(message)
        job = reply.get("job_id")
        if reply.get("status") != "queued" or not isinstance(job, str):
            raise NovaFlowServerError(f"{self.endpoint}: pipeline request (seed {seed}) refused: "
                                      f"{reply.get('error', reply)}")
        return job

    def status(self, job_id: str) -> dict:
        """The server's status record of a job (``status`` one of ``JOB_STATES``)."""
        reply = self.request({"type": "status", "job_id": job_id})
        state = reply.get("status")
        if state == "error":
            raise NovaFlowServerError(f"{self.endpoint}: status of job {job_id}: {reply.get('error')}")
        if state not in JOB_STATES:
            raise NovaFlowProtocolError(f"{self.endpoint}: job {job_id} has status {state!r}, "
                                        f"expected one of {JOB_STATES}")
        return reply

    def poll_jobs(self, job_ids, *, timeout: float, poll_interval: float = 5.0) -> Iterator[JobOutcome]:
        """Poll ``job_ids`` until each completes or fails, yielding each as it finishes; jobs
        unfinished ``timeout`` seconds from now are yielded with a NovaFlowTimeout."""
        deadline = time.monotonic() + float(timeout)
        pending, last = list(job_ids), {}
        while pending:
            for job in list(pending):
                record = self.status(job)
                last[job] = record["status"]
                if record["status"] == "completed":
                    pending.remove(job)
                    yield self._outcome(job, record)
                elif record["status"] == "failed":
                    pending.remove(job)
                    why = record.get("error", "no reason given")
                    yield JobOutcome(job, error=NovaFlowJobFailed(f"job {job} failed on the server: {why}"))
            remaining = deadline - time.monotonic()
            if pending and remaining <= 0:
                for job in pending:
                    yield JobOutcome(job, error=NovaFlowTimeout(f"job {job} still {last[job]} after {timeout:g} s"))
                return
            if pending:
                time.sleep(min(float(poll_interval), remaining))

    def _outcome(self, job: str, record: dict) -> JobOutcome:
        result = record.get("result")
        if not isinstance(result, dict):
            return JobOutcome(job, error=NovaFlowOutputError(f"job {job} completed without a result dict"))
        if result.get("status") != "success":
            why = result.get("error", result.get("status"))
            return JobOutcome(job, error=NovaFlowJobFailed(f"job {job} ended in error: {why}"))
        outputs = result.get("outputs")
        if not isinstance(outputs, dict):
            return JobOutcome(job, error=NovaFlowOutputError(f"job {job}: the result has no outputs dict"))
        return JobOutcome(job, outputs=outputs)
