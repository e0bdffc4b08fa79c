"""A vision-language teacher behind an OpenAI-compatible chat endpoint (how vLLM or SGLang serve the
paper's Qwen3.5-35B-A3B).

One PLAN per episode from the instruction and the first frame; one THINK per labelled chunk from the
instruction, the PLAN, the chunk's frame, the state and the gripper hint derived from the gripper's
opening. What the prompts say about the robot (what it is, what its state entries are) comes from its
profile (`robot_profiles.py`): an SO-101's prompts carry nothing of LIBERO's scenes. Replies are JSON,
validated against the schema (the THINK's gripper must agree with the hint); an invalid reply is
answered with the error and asked again, a bounded number of times. Transport errors (timeouts, refused
connections, HTTP 429 and 5xx) are retried with exponential backoff. The API key is read from an
environment variable and never logged.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import os
import re
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field

import numpy as np

from lerobot_cotinyvla.reasoning import GripperState, ReasoningFormatError, Think, format_plan, parse_think
from lerobot_cotinyvla.robot_profiles import LIBERO_PANDA, RobotProfile

logger = logging.getLogger(__name__)

API_KEY_ENV = "COTINYVLA_TEACHER_API_KEY"
MAX_SLOT_CHARS = 80


def system_prompt(robot: RobotProfile) -> str:
    return (
        f"You label demonstrations of a robot arm ({robot.description}) for a student policy. "
        "Answer with one JSON object and nothing else."
    )


class TeacherError(RuntimeError):
    """The teacher could not produce a valid answer (after retries and re-asks)."""


@dataclass
class TeacherEndpoint:
    base_url: str
    model: str
    api_key_env: str = API_KEY_ENV
    timeout_s: float = 120.0
    max_retries: int = 4
    backoff_s: float = 1.0
    max_reasks: int = 2
    temperature: float = 0.0
    # vLLM and SGLang pass this to the chat template: Qwen3.5 answers without its own <think> block.
    extra_body: dict = field(default_factory=lambda: {"chat_template_kwargs": {"enable_thinking": False}})


def image_part(frame: np.ndarray) -> dict:
    """An (H, W, 3) uint8 frame as an OpenAI image_url content part (PNG data URL)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(frame).save(buffer, format="PNG")
    encoded = base64.b64encode(buffer.getvalue()).decode("ascii")
    return {"type": "image_url", "image_url": {"url": f"data:image/png;base64,{encoded}"}}


class ChatClient:
    """Minimal chat-completions client (standard library only).

    Not huggingface_hub's `InferenceClient` or `http_backoff`: their session refuses every request, a
    vLLM server on localhost included, while HF_HUB_OFFLINE=1 (how offline clusters run), and
    `InferenceClient` does not retry an HTTP 500 (measured with huggingface_hub 1.33,
    `tests/test_http_teacher.py`).
    """

    def __init__(self, endpoint: TeacherEndpoint):
        self.endpoint = endpoint

    def complete(self, messages: list[dict]) -> str:
        endpoint = self.endpoint
        body = json.dumps(
            {"model": endpoint.model, "messages": messages, "temperature": endpoint.temperature, **endpoint.extra_body}
        )
        headers = {"Content-Type": "application/json"}
        api_key = os.environ.get(endpoint.api_key_env)
        if api_key:
            headers["Authorization"] = f"Bearer {api_key}"
        url = endpoint.base_url.rstrip("/") + "/chat/completions"
        for attempt in range(endpoint.max_retries + 1):
            request = urllib.request.Request(url, data=body.encode(), headers=headers, method="POST")
            try:
                with urllib.request.urlopen(request, timeout=endpoint.timeout_s) as response:
                    reply = json.loads(response.read())
                return reply["choices"][0]["message"]["content"]
            except urllib.error.HTTPError as e:
                if e.code != 429 and e.code < 500:
                    raise TeacherError(f"teacher endpoint {url} answered HTTP {e.code}: {e.read()[:200]!r}") from e
                problem = f"HTTP {e.code}"
            except (urllib.error.URLError, TimeoutError, ConnectionError) as e:
                problem = type(e).__name__ if not isinstance(e, urllib.error.URLError) else str(e.reason)
            except (KeyError, IndexError, json.JSONDecodeError) as e:
                problem = f"malformed chat-completions body ({e})"
            if attempt == endpoint.max_retries:
                raise TeacherError(f"teacher endpoint {url} failed {attempt + 1} times; last: {problem}")
            delay = endpoint.backoff_s * 2**attempt
            logger.warning("teacher request failed (%s); retry %d in %.1fs", problem, attempt + 1, delay)
            time.sleep(delay)
        raise AssertionError("unreachable")


def _json_object(text: str) -> dict:
    fenced = re.search(r"\{.*\}", text, flags=re.DOTALL)
    if fenced is None:
        raise ReasoningFormatError(f"no JSON object in the reply {text[:120]!r}")
    try:
        value = json.loads(fenced.group(0))
    except json.JSONDecodeError as e:
        raise ReasoningFormatError(f"the reply is not valid JSON ({e.msg})") from e
    if not isinstance(value, dict):
        raise ReasoningFormatError("the reply must be a JSON object")
    return value


def _slot(value, name: str) -> str:
    if not isinstance(value, str) or not value.strip() or "\n" in value.strip():
        raise ReasoningFormatError(f"'{name}' must be one non-empty line of text")
    if len(value.strip()) > MAX_SLOT_CHARS:
        raise ReasoningFormatError(f"'{name}' must be at most {MAX_SLOT_CHARS} characters")
    return value.strip()


def parse_plan_reply(text: str) -> list[str]:
    plan = _json_object(text).get("plan")
    if not isinstance(plan, list) or not 2 <= len(plan) <= 12:
        raise ReasoningFormatError("'plan' must be a list of 2 to 12 subgoals")
    subgoals = [_slot(goal, "plan[i]") for goal in plan]
    format_plan(subgoals)
    return subgoals


def parse_think_reply(text: str, num_plan_steps: int, gripper_hint: GripperState) -> str:
    reply = _json_object(text)
    step = reply.get("step")
    if not isinstance(step, int) or not 1 <= step <= num_plan_steps:
        raise ReasoningFormatError(f"'step' must be an integer from 1 to {num_plan_steps}")
    gripper = reply.get("gripper")
    if gripper not in {g.value for g in GripperState}:
        raise ReasoningFormatError(f"'gripper' must be one of {[g.value for g in GripperState]}, got {gripper!r}")
    if gripper != gripper_hint.value:
        raise ReasoningFormatError(f"'gripper' is {gripper} but the gripper's opening says {gripper_hint.value}")
    think = Think(step, _slot(reply.get("phase"), "phase"), GripperState(gripper), _slot(reply.get("next"), "next"))
    return parse_think(think.format(), num_plan_steps).format()


def parse_paraphrase_reply(text: str, instruction: str, count: int) -> list[str]:
    from lerobot_cotinyvla.data.paraphrase import is_executable

    paraphrases = _json_object(text).get("paraphrases")
    if not isinstance(paraphrases, list) or len({p for p in paraphrases if isinstance(p, str)}) < count:
        raise ReasoningFormatError(f"'paraphrases' must be a list of {count} distinct strings")
    unique = list(dict.fromkeys(p.strip() for p in paraphrases if isinstance(p, str) and p.strip()))
    lost = [p for p in unique if not is_executable(instruction, p)]
    if lost:
        raise ReasoningFormatError(f"these drop an object of the instruction: {lost[:3]}")
    if instruction in unique or len(unique) < count:
        raise ReasoningFormatError(f"need {count} distinct paraphrases that differ from the instruction")
    return unique[:count]


class VisionLanguageTeacher:
    def __init__(self, endpoint: TeacherEndpoint, client: ChatClient | None = None):
        self.endpoint = endpoint
        self.client = client or ChatClient(endpoint)

    def ask(self, content: list[dict], parse, robot: RobotProfile = LIBERO_PANDA):
        """Ask, validate with ``parse``; re-ask with the validation error at most ``max_reasks`` times."""
        messages = [{"role": "system", "content": system_prompt(robot)}, {"role": "user", "content": content}]
        for attempt in range(self.endpoint.max_reasks + 1):
            reply = self.client.complete(messages)
            try:
                return parse(reply)
            except ReasoningFormatError as e:
                if attempt == self.endpoint.max_reasks:
                    raise TeacherError(f"the teacher's reply stayed invalid after {attempt + 1} tries: {e}") from e
                messages += [
                    {"role": "assistant", "content": reply},
                    {"role": "user", "content": f"That reply is invalid: {e}. Answer again with the JSON object only."},
                ]
        raise AssertionError("unreachable")

    def paraphrase(self, instruction: str, count: int) -> list[str]:
        """LLM paraphrases, checked like the controlled ones (distinct, every object still named)."""
        text = (
            f"Instruction for a robot: {instruction}\nWrite {count} distinct paraphrases a person might say: vary "
            "the verb, use synonyms and different politeness, but keep every object and where it goes. "
            'Answer {"paraphrases": ["...", ...]}.'
        )
        return self.ask(
            [{"type": "text", "text": text}], lambda reply: parse_paraphrase_reply(reply, instruction, count)
        )

    def plan(self, instruction: str, first_frame: np.ndarray, robot: RobotProfile = LIBERO_PANDA) -> list[str]:
        text = (
            f"Instruction: {instruction}\nThis is the first camera frame of the episode. Break the instruction "
            'into 3 to 8 ordered, short subgoals. Answer {"plan": ["subgoal 1", "subgoal 2", ...]}.'
        )
        return self.ask([{"type": "text", "text": text}, image_part(first_frame)], parse_plan_reply, robot)

    def think(
        self,
        instruction: str,
        plan: list[str],
        frame: np.ndarray,
        state: np.ndarray,
        gripper_hint: GripperState,
        chunk: int,
        num_chunks: int,
        robot: RobotProfile = LIBERO_PANDA,
    ) -> str:
        numbered = "\n".join(f"{i}. {goal}" for i, goal in enumerate(plan, start=1))
        text = (
            f"Instruction: {instruction}\nPlan:\n{numbered}\nThis frame starts action chunk {chunk + 1} of "
            f"{num_chunks}. Robot state ({', '.join(robot.state_names)}): {np.round(state, 4).tolist()}. "
            f"Gripper according to its opening: {gripper_hint.value}.\n"
            'Answer {"step": <current plan step>, "phase": "<short description of that step>", '
            '"gripper": "OPEN|CLOSED|PARTIALLY_CLOSED", "next": "<short next action>"}.'
        )
        return self.ask(
            [{"type": "text", "text": text}, image_part(frame)],
            lambda reply: parse_think_reply(reply, len(plan), gripper_hint),
            robot,
        )
