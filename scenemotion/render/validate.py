"""The Khronos glTF validator (npm `gltf-validator`, pinned in package.json) run on our .glb files via node.

A check of the outputs, not a pipeline step: the tests and `benchmarks/export.py` call it. `make setup`
installs the package into `.venv/node` (`npm ci --prefix .venv/node`); `$SCENEMOTION_GLTF_VALIDATOR`
may name another `node_modules/gltf-validator` folder.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

#: the validator's script: reads the file named by argv, prints the JSON report (every issue listed)
_SCRIPT = """
const fs = require('fs');
const validator = require(process.argv[1]);
const data = fs.readFileSync(process.argv[2]);
validator.validateBytes(new Uint8Array(data), {maxIssues: 0, uri: process.argv[2]})
  .then((report) => { process.stdout.write(JSON.stringify(report)); })
  .catch((error) => { process.stderr.write(String(error)); process.exit(2); });
"""


def validator_package() -> Path | None:
    """The installed `gltf-validator` package folder, or None when it (or node) is missing."""
    env = os.environ.get("SCENEMOTION_GLTF_VALIDATOR")
    folder = Path(env) if env else Path(__file__).resolve().parents[2] / ".venv" / "node" / "node_modules" / \
        "gltf-validator"
    return folder if (folder / "package.json").is_file() and shutil.which("node") else None


def validate_glb(path: str | Path, timeout_s: float = 120.0) -> dict[str, Any]:
    """The validator's report of `path` (`issues.numErrors`, `numWarnings`, `numInfos`, `numHints`,
    `issues.messages`); raises RuntimeError when the validator is not installed or fails to run."""
    package = validator_package()
    if package is None:
        raise RuntimeError("the glTF validator is not installed: run `make setup` (needs node and npm)")
    done = subprocess.run(["node", "-e", _SCRIPT, str(package), str(Path(path).resolve())], capture_output=True,
                          text=True, timeout=timeout_s, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"gltf-validator failed on {path}: {done.stderr.strip()[:500]}")
    return json.loads(done.stdout)


def summary(report: dict[str, Any]) -> str:
    """One line: errors, warnings, infos, hints and the codes of any issue."""
    issues = report["issues"]
    codes = sorted({m["code"] for m in issues.get("messages", [])})
    return (f"{issues['numErrors']} errors, {issues['numWarnings']} warnings, {issues['numInfos']} infos, "
            f"{issues['numHints']} hints" + (f" ({', '.join(codes)})" if codes else ""))


__all__ = ["validator_package", "validate_glb", "summary"]
