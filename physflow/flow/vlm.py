"""Selection by a vision-language model: NovaFlow's rejection sampling over numbered flow images.

:class:`VLMSelector` draws each candidate flow on the real first frame (numbered ``#0``...),
sends the images and the task instruction to a :class:`VLMClient` and parses the answer
(``CHOICE: k`` and ``REASON: ...``). When the model refuses, times out, fails or answers
something unparseable, the geometric selector decides and the reason is logged and kept in the
:class:`physflow.flow.select.Selection` (``fallback``). :class:`ChatCompletionsClient` speaks the
OpenAI-compatible ``POST {base_url}/chat/completions`` API (OpenAI, vLLM, Ollama, LM Studio...):
one user message with the prompt as text and the images as base64 PNG data URLs.
"""

from __future__ import annotations

import base64
import logging
import re
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, Sequence

from physflow.flow.images import write_flow_images
from physflow.flow.select import GeometricSelector, Selection
from physflow.flow.types import ObjectFlow

if TYPE_CHECKING:
    from physflow.flow.generator import FlowRequest

log = logging.getLogger(__name__)


class VLMError(RuntimeError):
    """The model gave no usable answer: refused, timed out, failed or replied malformed."""


class VLMClient(Protocol):
    """A vision-language model endpoint: answers ``prompt`` about the images, as text."""

    def ask(self, prompt: str, images: Sequence[Path]) -> str: ...


def build_vlm_prompt(instruction: str, candidate_count: int) -> str:
    """The rejection-sampling prompt for ``candidate_count`` numbered flow images."""
    if candidate_count < 1:
        raise ValueError(f"candidate_count: expected >= 1, got {candidate_count}")
    return (
        f"The robot's task: \"{instruction.strip()}\".\n"
        f"You see {candidate_count} images numbered #0 to #{candidate_count - 1}. Each shows the "
        "first camera frame with the planned motion of the object drawn as coloured tracks: a "
        "small dot where a point starts, a line along its path, a large dot where it ends.\n"
        "Pick the candidate whose motion accomplishes the task most plausibly: the object moves "
        "towards the right goal, stays above the table and clear of other objects, moves "
        "smoothly without jumps, and keeps its shape if it is rigid.\n"
        "Answer in two lines:\nCHOICE: <number>\nREASON: <one sentence>"
    )


def parse_vlm_choice(reply: str, candidate_count: int) -> int:
    """The candidate index in a VLM reply (``CHOICE: k`` or a lone number); errors if absent."""
    m = re.search(r"CHOICE:\s*#?(\d+)", reply, flags=re.IGNORECASE)
    numbers = [m.group(1)] if m else re.findall(r"#?\b(\d+)\b", reply)
    if len(numbers) != 1:
        raise ValueError(f"parse_vlm_choice: no single candidate number in the reply {reply!r}")
    k = int(numbers[0])
    if not 0 <= k < candidate_count:
        raise ValueError(f"parse_vlm_choice: candidate {k} is out of range 0..{candidate_count - 1}")
    return k


def parse_vlm_reply(reply: str, candidate_count: int) -> tuple[int, str]:
    """(choice, reason): the reason is the ``REASON:`` line, else the reply without the choice."""
    choice = parse_vlm_choice(reply, candidate_count)
    m = re.search(r"REASON:\s*(.+)", reply, flags=re.IGNORECASE | re.DOTALL)
    reason = m.group(1) if m else re.sub(r"CHOICE:\s*#?\d+", "", reply, flags=re.IGNORECASE)
    return choice, " ".join(reason.split())


class ChatCompletionsClient:
    """An OpenAI-compatible chat-completions endpoint.

    Args:
        base_url: the API root, e.g. ``https://api.openai.com/v1`` (``/chat/completions`` is added).
        model: the model name. api_key: sent as ``Authorization: Bearer``; None: no header.
        timeout: seconds for the whole request. max_tokens: the answer's length limit.
    """

    def __init__(self, base_url: str, model: str, *, api_key: str | None = None, timeout: float = 60.0,
                 max_tokens: int = 300) -> None:
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model, self.api_key, self.timeout, self.max_tokens = model, api_key, float(timeout), int(max_tokens)

    def ask(self, prompt: str, images: Sequence[Path]) -> str:
        import httpx

        content = [{"type": "text", "text": prompt}]
        for path in images:
            data = base64.b64encode(Path(path).read_bytes()).decode()
            content.append({"type": "image_url", "image_url": {"url": f"data:image/png;base64,{data}"}})
        body = {"model": self.model, "messages": [{"role": "user", "content": content}],
                "max_tokens": self.max_tokens, "temperature": 0}
        headers = {} if self.api_key is None else {"Authorization": f"Bearer {self.api_key}"}
        try:
            response = httpx.post(self.url, json=body, headers=headers, timeout=self.timeout)
        except httpx.TimeoutException:
            raise VLMError(f"{self.url}: no answer within {self.timeout:g} s") from None
        except httpx.HTTPError as err:
            raise VLMError(f"{self.url}: request failed ({type(err).__name__}: {err})") from None
        if response.status_code >= 400:
            raise VLMError(f"{self.url}: HTTP {response.status_code}: {response.text[:200]}")
        try:
            choice = response.json()["choices"][0]
            message = choice["message"]
            if not isinstance(message, dict):
                raise TypeError
        except (ValueError, KeyError, IndexError, TypeError):
            raise VLMError(f"{self.url}: not a chat-completions answer: {response.text[:200]!r}") from None
        if message.get("refusal") or choice.get("finish_reason") == "content_filter":
            raise VLMError(f"{self.model} refused: {message.get('refusal') or 'content filter'}")
        text = message.get("content")
        if isinstance(text, list):  # some servers answer with content parts
            text = "".join(p.get("text", "") for p in text if isinstance(p, dict))
        if not isinstance(text, str) or not text.strip():
            raise VLMError(f"{self.model} answered with no text")
        return text


class VLMSelector:
    """Rejection sampling by a VLM, with the geometric selector as fallback and for the scores.

    Args:
        client: the model endpoint. image_dir: where the numbered images (``vlm_<i>.png``) go;
            None: a temporary folder, removed once the model has answered.
        fallback: the selector that decides when the VLM does not, and scores every flow
            (default: :class:`GeometricSelector` on the request).
    """

    def __init__(self, client: VLMClient, image_dir: str | Path | None = None, *,
                 fallback: GeometricSelector | None = None) -> None:
        self.client, self.image_dir = client, None if image_dir is None else Path(image_dir)
        self.fallback = fallback if fallback is not None else GeometricSelector()

    def select(self, flows: Sequence[ObjectFlow], request: "FlowRequest | None" = None) -> Selection:
        geometric = self.fallback.select(flows, request)
        try:
            if request is None or request.observation is None:
                raise VLMError("the request has no first frame to draw the flows on")
            with tempfile.TemporaryDirectory(prefix="physflow-vlm-") as scratch:
                obs = request.observation
                paths = write_flow_images(self.image_dir or scratch, obs.rgb, flows, obs.intrinsics,
                                          obs.world_to_camera, prefix="vlm")
                reply = self.client.ask(build_vlm_prompt(request.instruction, len(flows)), paths)
            try:
                choice, reason = parse_vlm_reply(reply, len(flows))
            except ValueError as err:
                raise VLMError(str(err)) from None
        except VLMError as err:
            log.warning("VLM selection failed (%s); the geometric selector decides", err)
            return Selection(geometric.index, geometric.scores, method="geometric", reason=geometric.reason,
                             fallback=str(err))
        return Selection(choice, geometric.scores, method="vlm", reason=reason)
