"""Building Forward requests: validation at the Python edge, files, and what reaches the proto."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.errors import PhysemeError
from physeme.v1 import worker_pb2 as pb
from physeme.worker.forward import (
    Contact,
    Dynamics,
    ForwardMode,
    RigidObject,
    build_forward_request,
    pose,
    read_obj,
    read_object_path,
)
from pydantic import ValidationError

TRIANGLE = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]])


def test_quasistatic_request_without_contact_is_the_plain_one() -> None:
    a = np.full((3, 2), 0.25)
    j = np.zeros((3, 3))
    request = build_forward_request(a, j)
    plain = pb.Forward(
        frames=[pb.ForwardInput(activations=[0.25, 0.25], jaw=[0, 0, 0])] * 3
    )
    assert request.SerializeToString() == plain.SerializeToString()


def test_dynamic_request_carries_time_step_damping_contact_and_objects() -> None:
    a = np.zeros((2, 1))
    j = np.zeros((2, 3))
    obj = RigidObject(
        name="tri",
        vertices_m=TRIANGLE,
        triangles=np.array([[0, 1, 2]]),
        poses=np.stack([pose([0, 0, 0.1]), pose([0, 0, 0.09], [0, 0, 10])]),
        attached_to="jaw",
    )
    request = build_forward_request(
        a,
        j,
        mode=ForwardMode.NEWMARK,
        frame_rate_hz=50.0,
        dynamics=Dynamics(substeps=3, rayleigh_mass_per_s=5.0),
        contact=Contact(teeth=False),
        objects=[obj],
    )
    assert request.mode == pb.Forward.NEWMARK
    assert request.frame_interval_s == pytest.approx(0.02)
    assert request.substeps == 3
    assert request.dynamics.HasField("rayleigh_mass_per_s")
    assert not request.dynamics.HasField("rayleigh_stiffness_s")
    assert request.contact.self_contact and not request.contact.teeth
    assert request.objects[0].attached_to == pb.RigidObject.JAW
    assert len(request.objects[0].poses) == 32
    assert request.objects[0].poses[11] == pytest.approx(0.1)  # row 2, column 3: tz


def test_bad_requests_are_refused_with_the_reason() -> None:
    a = np.zeros((2, 1))
    j = np.zeros((2, 3))
    with pytest.raises(PhysemeError, match="frame rate"):
        build_forward_request(a, j, mode=ForwardMode.BACKWARD_EULER)
    with pytest.raises(PhysemeError, match=r"\[-1, 1\]"):
        build_forward_request(a + 2.0, j)
    with pytest.raises(PhysemeError, match="jaw must be"):
        build_forward_request(a, np.zeros((3, 3)))
    three_poses = np.stack([pose([0, 0, 0])] * 3)
    obj = RigidObject(
        name="tri",
        vertices_m=TRIANGLE,
        triangles=np.array([[0, 1, 2]]),
        poses=three_poses,
    )
    with pytest.raises(PhysemeError, match="3 poses"):
        build_forward_request(a, j, objects=[obj])
    sheared = pose([0, 0, 0])
    sheared[0, 1] = 0.3
    with pytest.raises(ValidationError, match="rigid"):
        RigidObject(
            name="bad",
            vertices_m=TRIANGLE,
            triangles=np.array([[0, 1, 2]]),
            poses=sheared,
        )


def test_obj_and_object_path_files(tmp_path: Path) -> None:
    obj = tmp_path / "quad.obj"
    obj.write_text("v 0 0 0\nv 10 0 0\nv 10 10 0\nv 0 10 0\nf 1/1 2/2 3/3 4/4\n")
    vertices, triangles = read_obj(obj)
    assert vertices[2] == pytest.approx([0.01, 0.01, 0.0])
    assert triangles.tolist() == [[0, 1, 2], [0, 2, 3]]
    path = tmp_path / "path.csv"
    path.write_text("tx_mm,ty_mm,tz_mm,rz_deg\n0,0,100,0\n0,0,90,90\n")
    poses = read_object_path(path)
    assert poses.shape == (2, 4, 4)
    assert poses[1, :3, 3] == pytest.approx([0, 0, 0.09])
    assert poses[1, :3, :3] @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0])
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    with pytest.raises(PhysemeError, match="missing columns"):
        read_object_path(tmp_path / "bad.csv")
    (tmp_path / "bad.obj").write_text("v 0 0\n")
    with pytest.raises(PhysemeError, match="bad.obj:1"):
        read_obj(tmp_path / "bad.obj")
