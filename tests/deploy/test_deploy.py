"""deploy/: every manifest validated, every command it runs parsed by the real CLI.

How each file is checked (no network, no cluster, no container engine needed):

* Kubernetes kinds (the nightly CronJob, and the pod templates inside KubeRay's
  resources) against Kubernetes 1.33's JSON schemas in their strict form (unknown fields
  are errors), shipped as ``deploy/schemas/kubernetes-v1.33.json``;
* RayCluster and RayJob against ``deploy/schemas/kuberay-v1.json`` (KubeRay's ray.io/v1
  spec fields, written from its CRDs; pod templates by the Kubernetes schema);
* the compose file against the Compose Specification's schema
  (``deploy/schemas/compose-spec.json``);
* systemd units: parsed, required keys present, ``OnCalendar`` checked by
  ``systemd-analyze calendar``;
* the Slurm launcher: ``bash -n``, its ``#SBATCH`` lines, and the driver it starts;
* the Dockerfile: its stages and ``COPY --from`` references; its build stage runs
  ``deploy/setup.sh`` (what CI runs before the tests, so the build steps are exercised
  there); every shared library of the built binaries (``ldd``) comes from a package of
  its runtime stage; everything it copies exists after setup.

Every ``physeme ...`` command line in the manifests is parsed by the real CLI (click's
parser: unknown options or bad values fail), and every driver script they start exists
and accepts its options.
"""

from __future__ import annotations

import configparser
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import typer.main
import yaml

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
SCHEMAS = DEPLOY / "schemas"
#: Where the image and the units put the repository.
INSTALL_ROOT = "/opt/physeme"


def _defs() -> dict[str, Any]:
    kubernetes = json.loads((SCHEMAS / "kubernetes-v1.33.json").read_text())["$defs"]
    kuberay = json.loads((SCHEMAS / "kuberay-v1.json").read_text())["$defs"]
    return {**kubernetes, **kuberay}


def validation_errors(document: Any, definition: str) -> list[str]:
    """Schema errors of a Kubernetes/KubeRay document, as 'path: message' lines."""
    validator = jsonschema.Draft202012Validator(
        {"$defs": _defs(), "$ref": f"#/$defs/{definition}"}
    )
    return [
        f"{'/'.join(map(str, error.absolute_path)) or '(root)'}: {error.message}"
        for error in sorted(
            validator.iter_errors(document), key=lambda e: list(map(str, e.path))
        )
    ]


def load_yaml(path: Path) -> Any:
    return yaml.safe_load(path.read_text())


def pinned(package: str) -> str:
    for line in (REPO / "orchestrator" / "requirements.lock").read_text().splitlines():
        name, _, version = line.partition("==")
        if name.strip().lower() == package:
            return version.strip()
    raise AssertionError(f"{package} is not pinned in requirements.lock")


def project_version() -> str:
    text = (REPO / "orchestrator" / "pyproject.toml").read_text()
    match = re.search(r'^version = "([^"]+)"', text, re.MULTILINE)
    assert match
    return match.group(1)


def parse_physeme(args: list[str]) -> dict[str, Any]:
    """Parses a ``physeme`` command line with the real CLI, without running it."""
    from physeme.cli.main import app

    # Typer bundles its own click: tell groups by their subcommands, not by class.
    command: Any = typer.main.get_command(app)
    rest = list(args)
    names = ["physeme"]
    while hasattr(command, "commands"):
        assert rest, f"physeme {' '.join(args)}: no command after {' '.join(names)}"
        name = rest.pop(0)
        sub = command.commands.get(name)
        assert sub is not None, (
            f"physeme {' '.join(args)}: no command {name!r} in {' '.join(names)}"
        )
        command = sub
        names.append(name)
    context = command.make_context(" ".join(names), rest)
    return dict(context.params)


def check_driver(entrypoint: str) -> None:
    """A ``python /opt/physeme/...py --opt ...`` entrypoint: the script and its options exist."""
    words = shlex.split(entrypoint)
    assert words[0] == "python", entrypoint
    script = REPO / Path(words[1]).relative_to(INSTALL_ROOT)
    assert script.is_file(), f"{entrypoint}: {script} does not exist"
    helped = subprocess.run(
        [sys.executable, str(script), "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert helped.returncode == 0, helped.stderr
    for option in (w for w in words[2:] if w.startswith("--")):
        assert option in helped.stdout, f"{script.name} has no option {option}"


def container_specs(pod_template: dict[str, Any]) -> list[dict[str, Any]]:
    return list(pod_template["spec"]["containers"])


# --- Kubernetes and KubeRay ----------------------------------------------------------


def test_the_schemas_catch_mistakes() -> None:
    """The validator itself: a wrong field, type or enum is an error, with its path."""
    cron = load_yaml(DEPLOY / "nightly" / "cronjob.yaml")
    assert validation_errors(cron, "io.k8s.api.batch.v1.CronJob") == []
    typo = json.loads(json.dumps(cron))
    typo["spec"]["jobTemplate"]["spec"]["template"]["spec"]["containers"][0][
        "imagePullPolice"
    ] = "x"
    errors = validation_errors(typo, "io.k8s.api.batch.v1.CronJob")
    assert len(errors) == 1 and "imagePullPolice" in errors[0]
    assert errors[0].startswith("spec/jobTemplate/spec/template/spec/containers/0")
    wrong_type = json.loads(json.dumps(cron))
    wrong_type["spec"]["successfulJobsHistoryLimit"] = "three"
    assert validation_errors(wrong_type, "io.k8s.api.batch.v1.CronJob")

    cluster = load_yaml(DEPLOY / "kuberay" / "raycluster.yaml")
    number = json.loads(json.dumps(cluster))
    number["spec"]["headGroupSpec"]["rayStartParams"]["num-cpus"] = (
        0  # must be a string
    )
    assert any(
        "num-cpus" in e for e in validation_errors(number, "io.ray.v1.RayCluster")
    )
    bad_pod = json.loads(json.dumps(cluster))
    bad_pod["spec"]["workerGroupSpecs"][0]["template"]["spec"]["containers"][0][
        "resources"
    ] = {"requests": {"cpu": ["16"]}}
    assert validation_errors(bad_pod, "io.ray.v1.RayCluster")
    job = load_yaml(DEPLOY / "kuberay" / "rayjob.yaml")
    both = json.loads(json.dumps(job))
    both["spec"]["clusterSelector"] = {"ray.io/cluster": "physeme"}
    assert validation_errors(both, "io.ray.v1.RayJob"), (
        "rayClusterSpec and clusterSelector"
    )


@pytest.mark.parametrize(
    ("path", "definition"),
    [
        ("kuberay/raycluster.yaml", "io.ray.v1.RayCluster"),
        ("kuberay/rayjob.yaml", "io.ray.v1.RayJob"),
        ("nightly/cronjob.yaml", "io.k8s.api.batch.v1.CronJob"),
    ],
)
def test_kubernetes_manifests_validate(path: str, definition: str) -> None:
    documents = [d for d in yaml.safe_load_all((DEPLOY / path).read_text()) if d]
    assert len(documents) == 1
    errors = validation_errors(documents[0], definition)
    assert errors == [], f"{path}:\n" + "\n".join(errors)


def test_kuberay_resources_match_the_release() -> None:
    ray = pinned("ray")
    image = f"physeme:{project_version()}"
    cluster = load_yaml(DEPLOY / "kuberay" / "raycluster.yaml")["spec"]
    job = load_yaml(DEPLOY / "kuberay" / "rayjob.yaml")["spec"]
    for spec in (cluster, job["rayClusterSpec"]):
        assert spec["rayVersion"] == ray, "rayVersion must be the pinned ray"
        assert spec["headGroupSpec"]["rayStartParams"]["num-cpus"] == "0"
        templates = [spec["headGroupSpec"]["template"]] + [
            group["template"] for group in spec["workerGroupSpecs"]
        ]
        for template in templates:
            for container in container_specs(template):
                assert container["image"] == image
        head_env = {
            e["name"]
            for e in container_specs(spec["headGroupSpec"]["template"])[0]["env"]
        }
        assert "PHYSEME_STORE_URL" in head_env, (
            "the driver (on the head) needs the store"
        )
        for group in spec["workerGroupSpecs"]:
            assert group["minReplicas"] <= group["replicas"] <= group["maxReplicas"]
    check_driver(job["entrypoint"])
    assert job["shutdownAfterJobFinishes"] is True


def test_the_cronjob_runs_a_valid_rebuild() -> None:
    cron = load_yaml(DEPLOY / "nightly" / "cronjob.yaml")
    assert cron["spec"]["concurrencyPolicy"] == "Forbid"
    fields = cron["spec"]["schedule"].split()
    assert len(fields) == 5, "a CronJob schedule has five fields"
    (container,) = container_specs(cron["spec"]["jobTemplate"]["spec"]["template"])
    assert container["image"] == f"physeme:{project_version()}"
    # The image's entrypoint is `physeme`: args are a physeme command line.
    params = parse_physeme(container["args"])
    assert str(params["labels"]) == "/data/labels"
    mounted = {m["mountPath"] for m in container["volumeMounts"]}
    assert "/data" in mounted


# --- systemd -------------------------------------------------------------------------


def read_unit(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=True)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(path.read_text())
    return parser


def test_systemd_units() -> None:
    service = read_unit(DEPLOY / "nightly" / "physeme-rebuild.service")
    timer = read_unit(DEPLOY / "nightly" / "physeme-rebuild.timer")
    assert service["Service"]["Type"] == "oneshot"
    exec_start = shlex.split(service["Service"]["ExecStart"])
    assert exec_start[0] == f"{INSTALL_ROOT}/.venv/bin/physeme"
    parse_physeme(exec_start[1:])
    assert timer["Timer"]["Unit"] == "physeme-rebuild.service"
    assert timer["Install"]["WantedBy"] == "timers.target"
    calendar = timer["Timer"]["OnCalendar"]
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.fail("systemd-analyze is missing (Debian package systemd)")
    checked = subprocess.run(
        [analyze, "calendar", calendar], capture_output=True, text=True, check=False
    )
    assert checked.returncode == 0, checked.stderr
    assert "Next elapse" in checked.stdout
    bad = subprocess.run(
        [analyze, "calendar", "*-*-* 25:00:00"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode != 0, (
        "systemd-analyze must refuse a bad time (the check can fail)"
    )
    # The CronJob and the timer run the same command at the same time.
    cron = load_yaml(DEPLOY / "nightly" / "cronjob.yaml")
    minute, hour = cron["spec"]["schedule"].split()[:2]
    assert calendar.endswith(f"{int(hour):02d}:{int(minute):02d}:00")
    (container,) = container_specs(cron["spec"]["jobTemplate"]["spec"]["template"])
    assert exec_start[1:3] == container["args"][:2]


# --- Slurm -----------------------------------------------------------------------------


def test_slurm_launcher() -> None:
    script = DEPLOY / "slurm" / "physeme-ray.sbatch"
    assert os.access(script, os.X_OK)
    syntax = subprocess.run(
        ["bash", "-n", str(script)], capture_output=True, text=True, check=False
    )
    assert syntax.returncode == 0, syntax.stderr
    text = script.read_text()
    directives = dict(
        re.findall(r"^#SBATCH --([a-z-]+)(?:=(\S+))?", text, re.MULTILINE)
    )
    assert {"nodes", "ntasks-per-node", "time", "signal"} <= directives.keys()
    assert directives["ntasks-per-node"] == "1"
    assert directives["signal"].startswith("B:TERM@"), (
        "the batch shell must get the TERM"
    )
    assert re.search(r"^\s*srun .*\\\n\s*ray start --head", text, re.MULTILINE)
    assert re.search(
        r"^\s*srun .*--exclude=\"\$head_node\" \\\n\s*ray start --address",
        text,
        re.MULTILINE,
    )
    driver = re.search(r'python "\$home/(deploy/ray/submit_job\.py)" (.*) &', text)
    assert driver, "the launcher must start the Ray driver"
    check_driver(
        f"python {INSTALL_ROOT}/{driver.group(1)} --address x --workers 1 --job-id 1"
    )


# --- compose -----------------------------------------------------------------------------


def test_compose_file() -> None:
    compose = load_yaml(DEPLOY / "compose" / "compose.yaml")
    schema = json.loads((SCHEMAS / "compose-spec.json").read_text())
    errors = [
        f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
        for e in jsonschema.Draft201909Validator(schema).iter_errors(compose)
    ]
    assert errors == []
    wrong = json.loads(json.dumps(compose))
    wrong["services"]["api"]["port"] = ["8080:8080"]
    assert list(jsonschema.Draft201909Validator(schema).iter_errors(wrong))
    services = compose["services"]
    assert {"postgres", "api", "runner"} <= services.keys()
    assert services["api"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["runner"]["depends_on"]["api"]["condition"] == "service_healthy"
    for name in ("api", "runner"):
        service = services[name]
        assert service["build"]["dockerfile"] == "deploy/container/Dockerfile"
        assert (
            DEPLOY
            / "compose"
            / service["build"]["context"]
            / service["build"]["dockerfile"]
        ).is_file()
        assert service["environment"]["PHYSEME_STORE_URL"].startswith(
            "postgresql+psycopg://"
        )
        parse_physeme(list(service["command"]))
    database = services["postgres"]["environment"]["POSTGRES_DB"]
    assert services["api"]["environment"]["PHYSEME_STORE_URL"].endswith(f"/{database}")


# --- the container image ---------------------------------------------------------------


def dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    logical: list[str] = []
    pending = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        logical.append(pending + line)
        pending = ""
    assert not pending, f"{path}: a continuation line ends the file"
    result = []
    for line in logical:
        word, _, rest = line.partition(" ")
        result.append((word.upper(), rest.strip()))
    return result


def runtime_packages() -> set[str]:
    lines = (DEPLOY / "container" / "runtime-packages.txt").read_text().splitlines()
    return {line.strip() for line in lines if line.strip() and not line.startswith("#")}


def library_packages(binary: Path) -> dict[str, str]:
    """{shared library path: Debian package} for what ``ldd`` resolves for ``binary``."""
    listed = subprocess.run(
        ["ldd", str(binary)], capture_output=True, text=True, check=True
    )
    assert "not found" not in listed.stdout, listed.stdout
    libraries = re.findall(r"=>\s+(/\S+)", listed.stdout)
    spellings: dict[str, list[str]] = {}
    for library in libraries:
        candidates = [library, os.path.realpath(library)]
        # Debian 12 merges /lib into /usr/lib; dpkg knows one of the two spellings.
        candidates += [
            c.replace("/usr/lib/", "/lib/", 1)
            if c.startswith("/usr/lib/")
            else "/usr" + c
            for c in list(candidates)
        ]
        spellings[library] = candidates
    # One dpkg call for all (it prints "package: path" for each path it knows).
    every = sorted({c for candidates in spellings.values() for c in candidates})
    searched = subprocess.run(
        ["dpkg", "-S", *every], capture_output=True, text=True, check=False
    )
    known = {}
    for line in searched.stdout.splitlines():
        package, _, path = line.partition(": ")
        known[path.strip()] = package.split(":")[0]
    owners = {}
    for library, candidates in spellings.items():
        package = next((known[c] for c in candidates if c in known), None)
        assert package, f"{binary.name}: no Debian package owns {library}"
        owners[library] = package
    return owners


def test_dockerfile_stages_and_build_steps() -> None:
    instructions = dockerfile_instructions(DEPLOY / "container" / "Dockerfile")
    stages = [
        re.split(r"\s+as\s+", args, flags=re.IGNORECASE)
        for op, args in instructions
        if op == "FROM"
    ]
    assert [s[1] for s in stages] == ["build", "runtime"], stages
    assert stages[1][0].endswith("-slim")
    copies_from = [
        args for op, args in instructions if op == "COPY" and args.startswith("--from=")
    ]
    assert copies_from and all(args.startswith("--from=build ") for args in copies_from)
    # The build stage runs the very script CI runs (make test → deploy/setup.sh).
    build_stage = instructions[
        : next(
            i
            for i, (op, a) in enumerate(instructions)
            if op == "FROM" and "runtime" in a
        )
    ]
    runs = " ".join(args for op, args in build_stage if op == "RUN")
    assert "deploy/setup.sh" in runs
    makefile = (REPO / "Makefile").read_text()
    assert re.search(r"^setup:\n\tdeploy/setup\.sh", makefile, re.MULTILINE)
    assert re.search(r"^test: setup$", makefile, re.MULTILINE)
    # Everything the runtime stage copies from the build exists here after setup.sh.
    for args in copies_from:
        sources = args.split()[1:-1]
        for source in sources:
            local = REPO / Path(source).relative_to(INSTALL_ROOT)
            assert local.exists(), f"COPY --from=build {source}: {local} is not built"
    env = " ".join(args for op, args in instructions if op == "ENV")
    assert "PHYSEME_WORKER_BINARY=/opt/physeme/build/workers/physeme-worker" in env
    entry = json.loads(next(args for op, args in instructions if op == "ENTRYPOINT"))
    assert entry == ["physeme"]
    parse_physeme(json.loads(next(args for op, args in instructions if op == "CMD")))
    ignore = (DEPLOY / "container" / "Dockerfile.dockerignore").read_text().split()
    assert {".venv", "build", "**/node_modules"} <= set(ignore)


@pytest.mark.parametrize("binary", ["physeme-worker", "physeme-model"])
def test_runtime_image_has_every_shared_library(binary: str) -> None:
    path = REPO / "build" / "workers" / binary
    if not path.is_file():
        pytest.fail(f"{path} is missing: run deploy/setup.sh")
    needed = library_packages(path)
    missing = {lib: pkg for lib, pkg in needed.items() if pkg not in runtime_packages()}
    assert missing == {}, (
        "add these packages to deploy/container/runtime-packages.txt: "
        + ", ".join(sorted(set(missing.values())))
    )


def test_runtime_packages_exist_in_debian() -> None:
    """Each runtime package is known to apt here (same Debian release as the image)."""
    names = sorted(runtime_packages())
    shown = subprocess.run(
        ["apt-cache", "show", "--no-all-versions", *names],
        capture_output=True,
        text=True,
        check=False,
    )
    found = set(re.findall(r"^Package: (\S+)$", shown.stdout, re.MULTILINE))
    assert set(names) <= found, f"unknown to apt: {sorted(set(names) - found)}"


def test_readme_documents_every_file() -> None:
    readme = (DEPLOY / "README.md").read_text()
    for path in sorted(DEPLOY.rglob("*")):
        if (
            path.is_file()
            and "__pycache__" not in path.parts
            and path.name != "README.md"
        ):
            relative = path.relative_to(DEPLOY).as_posix()
            if relative.startswith("ray/"):
                continue  # documented in deploy/ray/README.md
            assert relative in readme, f"deploy/README.md does not mention {relative}"
