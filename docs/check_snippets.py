"""Run the Python code shown in the docs pages and check their printed output.

Every ```` ```python ```` block of a page runs, in page order, in one namespace per page and in
a temporary working folder. When a ```` ```text ```` block follows a Python block directly (only
blank lines between them), the block's standard output must equal it, so outputs pasted into
the pages stay true. PILCO training runs with small budgets unless ``--full`` is given: the
pages show realistic settings, which take far longer than a docs check should.

Usage: ``.venv/bin/python docs/check_snippets.py [--full] [page.md ...]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import sys
import tempfile
import traceback
from pathlib import Path

DOCS = Path(__file__).resolve().parent
FENCE = re.compile(r"^(`{3,})\s*([^\s`]*)")


def blocks(text: str) -> list[tuple[str, str, int]]:
    """Fenced blocks as (language, code, first line number); blank lines between fences are
    kept as ("", "", n) markers so that adjacency can be tested."""
    out: list[tuple[str, str, int]] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            out.append(("", "" if not lines[i].strip() else "prose", i + 1))
            i += 1
            continue
        fence, lang = m.group(1), m.group(2)
        start = i + 1
        i += 1
        body = []
        while i < len(lines) and not lines[i].startswith(fence):
            body.append(lines[i])
            i += 1
        out.append((lang, "\n".join(body) + "\n", start))
        i += 1
    return out


def quick_pilco() -> None:
    """Clamp PiPILCO's budgets so the pages' training examples run in seconds."""
    import pi_pilco

    base = pi_pilco.PiPILCO

    class PiPILCO(base):  # type: ignore[misc, valid-type]
        def __init__(self, policy, env, **kwargs):
            kwargs["horizon"] = min(kwargs.get("horizon", 40), 10)
            kwargs["policy_iterations"] = 3
            kwargs["gp_iterations"] = 5
            kwargs["initial_state_samples"] = 30
            kwargs.pop("episode_steps", None)
            if policy == "RBFPolicy":
                kwargs["policy_kwargs"] = {**(kwargs.get("policy_kwargs") or {}), "n_basis": 5}
            super().__init__(policy, env, **kwargs)

        def learn(self, total_timesteps, *args, **kwargs):
            steps = 3 * self.control_steps
            return super().learn(min(total_timesteps, steps), *args, **kwargs)

    PiPILCO.__name__ = PiPILCO.__qualname__ = "PiPILCO"
    pi_pilco.PiPILCO = PiPILCO


def run_page(page: Path) -> int:
    import numpy as np

    with np.printoptions():  # a page's print options do not leak into the next page
        return _run_page(page)


def _run_page(page: Path) -> int:
    items = blocks(page.read_text())
    namespace: dict[str, object] = {"__name__": "__docs__"}
    failures = 0
    n_run = 0
    for index, (lang, code, line) in enumerate(items):
        if lang != "python":
            continue
        n_run += 1
        buffer = io.StringIO()
        try:
            with contextlib.redirect_stdout(buffer):
                exec(compile(code, f"{page.name}:{line}", "exec"), namespace)
        except Exception:
            failures += 1
            print(f"FAIL {page.name}:{line}: the block raised\n{traceback.format_exc()}")
            continue
        following = next((b for b in items[index + 1 :] if b[1] != ""), None)
        if following is not None and following[0] == "text":
            got, want = buffer.getvalue().rstrip(), following[1].rstrip()
            if got != want:
                failures += 1
                print(f"FAIL {page.name}:{line}: output differs\n--- shown\n{want}\n--- got\n{got}")
    print(f"{page.name}: {n_run} blocks, {failures} failures")
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pages", nargs="*", type=Path)
    parser.add_argument("--full", action="store_true", help="train with the pages' budgets")
    args = parser.parse_args()
    pages = [p.resolve() for p in args.pages] or sorted(DOCS.glob("*.md"))
    os.environ.setdefault("MUJOCO_GL", "disable")
    sys.path.insert(0, str(DOCS.parent))
    sys.path.insert(0, str(DOCS / "examples"))
    import torch

    torch.set_num_threads(1)
    if not args.full:
        quick_pilco()
    failures = 0
    for page in pages:
        with tempfile.TemporaryDirectory() as tmp:
            cwd = os.getcwd()
            os.chdir(tmp)
            try:
                failures += run_page(page)
            finally:
                os.chdir(cwd)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
