"""A local server that speaks the chat-completions protocol, scripted to misbehave, for the teacher tests."""

from __future__ import annotations

import json
import re
import threading
import time
from collections import Counter
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class ScriptedTeacher:
    """Answers PLAN and THINK prompts correctly, except for the faults scheduled by request number."""

    def __init__(self, faults: dict[int, str] | None = None, delay_s: float = 0.0):
        self.faults = faults or {}
        self.delay_s = delay_s
        self.requests = 0
        self.prompts: Counter[str] = Counter()
        self.authorization: list[str | None] = []
        self.conversations: list[str] = []  # the system prompt and the first question of each request
        self.lock = threading.Lock()

    def reply(self, body: dict, authorization: str | None) -> tuple[int, str]:
        with self.lock:
            self.requests += 1
            number = self.requests
            self.authorization.append(authorization)
        text = next(p["text"] for p in body["messages"][1]["content"] if p["type"] == "text")
        with self.lock:
            self.prompts[text.split("Answer")[0] if len(body["messages"]) == 2 else "reask"] += 1
            self.conversations.append(body["messages"][0]["content"] + "\n" + text)
        fault = self.faults.get(number)
        if fault == "http500":
            return 500, "overloaded"
        if fault == "timeout":
            time.sleep(2.0)
        if self.delay_s:
            time.sleep(self.delay_s)
        if fault == "malformed":
            return 200, self.completion("Sure! Here is the plan: {step: one")
        if fault == "bad_gripper":
            return 200, self.completion('{"step": 1, "phase": "reach", "gripper": "HALF_OPEN", "next": "grasp"}')
        if "Write 20 distinct paraphrases" in text:
            instruction = re.search(r"Instruction for a robot: (.+)\n", text).group(1)
            from lerobot_cotinyvla.data.paraphrase import paraphrases_for

            return 200, self.completion(json.dumps({"paraphrases": paraphrases_for(instruction, seed=1)}))
        if "Break the instruction" in text:
            return 200, self.completion('{"plan": ["reach the bowl", "grasp the bowl", "place the bowl"]}')
        hint = re.search(r"according to its opening: (\w+)", text).group(1)
        return 200, self.completion(
            json.dumps({"step": 1, "phase": "reach the bowl", "gripper": hint, "next": "grasp"})
        )

    @staticmethod
    def completion(content: str) -> str:
        return json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]})


def serve(teacher: ScriptedTeacher) -> tuple[ThreadingHTTPServer, str]:
    class Handler(BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802 (http.server's naming)
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            status, payload = teacher.reply(body, self.headers.get("Authorization"))
            try:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.end_headers()
                self.wfile.write(payload.encode())
            except BrokenPipeError:  # the client gave up (timeout test)
                pass

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/v1"
