"""A lollipop held at the lips, teeth on, and the benchmark's synthesized fast sentence.

The ball (8 mm radius, 2.2 mm facets) is finer than the lips' skin triangles
(5–6 mm), so only the contact of its own vertices against the skin triangles
keeps it from slipping in between the skin vertices; the lips pushed back
meet the teeth, whose derived slab must give a continuous energy for Newton
to converge. Both ran into failed frames before (21 of 24).
"""

from __future__ import annotations

import numpy as np
from physeme.model.bundle import ModelBundle
from physeme.worker.bench_dynamics import (
    held_ball_centre,
    input_statistics,
    lips_centre,
    lollipop,
    speech_sentence,
)
from physeme.worker.forward import (
    Contact,
    Dynamics,
    ForwardMode,
    RigidObject,
    build_forward_request,
    pose,
    run_forward,
)
from physeme.worker.process import WorkerProcess


def test_a_ball_pressed_on_the_lips_converges_and_stays_outside_the_skin(
    face_worker: WorkerProcess, small_face: ModelBundle
) -> None:
    ball, triangles = lollipop()
    radius = float(np.linalg.norm(ball, axis=1).max())
    centre = lips_centre(small_face)
    assert abs(centre[0]) < 1e-9 and abs(centre[1]) < 0.005, "the lips meet near y = 0"
    held = held_ball_centre(small_face, radius, 0.0015)
    frames = 8
    # From 1 mm off the lips to 1.5 mm into them (rest shape) over 4 frames, then held.
    gap = np.clip(1.0 - np.arange(frames) / 4, 0.0, 1.0) * 0.0025
    candy = RigidObject(
        name="lollipop",
        vertices_m=ball,
        triangles=triangles,
        poses=np.stack([pose(held + np.array([0.0, 0.0, g])) for g in gap]),
    )
    result = run_forward(
        face_worker,
        build_forward_request(
            np.zeros((frames, len(small_face.muscle_names))),
            np.zeros((frames, 3)),
            mode=ForwardMode.BACKWARD_EULER,
            frame_rate_hz=100.0,
            dynamics=Dynamics(substeps=2),
            contact=Contact(),
            objects=[candy],
        ),
    )
    assert result.failed_frames == 0, result.status
    assert result.active_contacts[-1] > 0
    # The lips gave way: the skin was 1.5 mm inside the ball at rest.
    depth = radius - np.linalg.norm(result.skin_m[-1] - held, axis=1)
    assert depth.max() < 5e-4, (
        f"a skin vertex is {depth.max() * 1e3:.2f} mm inside the ball"
    )
    assert result.max_penetration_m[-1] < 5e-4
    moved = np.linalg.norm(result.skin_m[-1] - result.skin_m[0], axis=1).max()
    assert moved > 1e-3, "the ball pushes the lips back by more than 1 mm"


def test_the_benchmark_sentence_is_fast_synthesized_speech(
    small_face: ModelBundle,
) -> None:
    activations, jaw, facts = speech_sentence(small_face.muscle_names, rate_hz=100.0)
    assert activations.shape == (len(jaw), len(small_face.muscle_names))
    assert 50.0 < facts["phone_ms_mean"] < 75.0, facts
    assert {"b", "m", "uw", "iy"} <= set(facts["phones"])
    assert (
        0.0 <= activations.min()
        and activations.max() <= 1.0
        and activations.max() > 0.3
    )
    # Jaw in the worker's units: radians (opening up to ~20°), slides in metres.
    assert 0.05 < jaw[:, 0].max() < 0.4 and np.abs(jaw[:, 1:]).max() < 0.01
    slower, slow_jaw, slow_facts = speech_sentence(
        small_face.muscle_names, rate_wpm=140, rate_hz=100.0
    )
    assert slow_facts["phone_ms_mean"] > 1.5 * facts["phone_ms_mean"]
    # Faster speech has a larger third derivative of its input.
    fast_jerk = input_statistics(activations, jaw, 100.0)["activation_rms_jerk_per_s3"]
    slow_jerk = input_statistics(slower, slow_jaw, 100.0)["activation_rms_jerk_per_s3"]
    assert fast_jerk > 1.5 * slow_jerk
