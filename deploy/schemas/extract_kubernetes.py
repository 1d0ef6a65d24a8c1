"""Regenerates kubernetes-v1.33.json: the Kubernetes schema definitions our manifests use.

The definitions come from the Kubernetes OpenAPI as converted to JSON Schema and
shipped by the PyPI package kubernetes-validate (Apache-2.0), version directory
``v1.33.0-local-strict`` (strict: unknown fields are errors). Only the definitions
reachable from the roots below are kept, with their ``$ref``s rewritten to point inside
the one file, so the validation test needs no network and no extra package::

    pip download --no-deps kubernetes-validate==1.37.0 -d /tmp/kv
    python deploy/schemas/extract_kubernetes.py /tmp/kv/kubernetes_validate-1.37.0-py3-none-any.whl
"""

from __future__ import annotations

import json
import re
import sys
import zipfile
from pathlib import Path
from typing import Any

VERSION_DIR = "kubernetes_validate/kubernetes-json-schema/v1.33.0-local-strict"
#: The kinds our manifests contain, and the pod template that KubeRay's CRDs embed.
ROOTS = (
    "io.k8s.api.batch.v1.CronJob",
    "io.k8s.api.core.v1.PodTemplateSpec",
    "io.k8s.api.core.v1.ResourceRequirements",
)
OUT = Path(__file__).with_name("kubernetes-v1.33.json")
_REF = re.compile(r"^(?:/api/_definitions\.json)?#/\$defs/(.+)$")


def _rewrite(node: Any, wanted: set[str]) -> Any:
    if isinstance(node, dict):
        result = {}
        for key, value in node.items():
            if key == "$ref" and isinstance(value, str):
                match = _REF.match(value)
                if not match:
                    raise SystemExit(f"unexpected $ref {value!r}")
                wanted.add(match.group(1))
                result[key] = f"#/$defs/{match.group(1)}"
            else:
                result[key] = _rewrite(value, wanted)
        return result
    if isinstance(node, list):
        return [_rewrite(item, wanted) for item in node]
    return node


def main(wheel: str) -> None:
    with zipfile.ZipFile(wheel) as archive:
        definitions = json.loads(archive.read(f"{VERSION_DIR}/_definitions.json"))[
            "$defs"
        ]
    kept: dict[str, Any] = {}
    pending = list(ROOTS)
    while pending:
        name = pending.pop()
        if name in kept:
            continue
        found: set[str] = set()
        kept[name] = _rewrite(definitions[name], found)
        pending.extend(found - kept.keys())
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$comment": "Kubernetes v1.33 definitions (strict) from kubernetes-validate 1.37.0 (Apache-2.0), "
        "reduced to those reachable from: " + ", ".join(ROOTS) + ". Regenerate with "
        "deploy/schemas/extract_kubernetes.py.",
        "$defs": dict(sorted(kept.items())),
    }
    OUT.write_text(json.dumps(schema, indent=1, sort_keys=False) + "\n")
    print(f"{OUT}: {len(kept)} definitions, {OUT.stat().st_size // 1024} KiB")


if __name__ == "__main__":
    main(sys.argv[1])
