"""Physemes from the store: records of a set as :class:`Physeme` objects, grouped by phone."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable

from sqlalchemy.orm import Session

from physeme.align.phones import Phone
from physeme.physemes.physeme import Physeme
from physeme.store.models import PhysemeRecord, PhysemeSet
from physeme.store.physemes import get_set, list_records, load_current_records


def physeme_from_record(record: PhysemeRecord) -> Physeme:
    """The physeme a store record holds (arrays decoded, float32)."""
    return Physeme(
        label=Phone(record.label),
        left=None if record.left_label is None else Phone(record.left_label),
        right=None if record.right_label is None else Phone(record.right_label),
        take=record.take,
        rate_hz=record.rate_hz,
        start_frame=record.start_frame,
        t0_s=record.t0_s,
        t1_s=record.t1_s,
        lead_in_s=record.lead_in_s,
        lead_out_s=record.lead_out_s,
        activations=record.array("activations"),
        jaw=record.array("jaw"),
        head_linear_velocity=record.array("head_linear_velocity"),
        head_angular_velocity=record.array("head_angular_velocity"),
        has_head_motion=record.has_head_motion,
        quality=record.quality,
        residual_rms_mm=record.residual_rms_mm,
        residual_max_mm=record.residual_max_mm,
        failed_fraction=record.failed_fraction,
        take_id=record.take_id,
    )


def load_current_physemes(session: Session) -> tuple[PhysemeSet, list[Physeme]] | None:
    """The current set and its physemes (one consistent read), or None before any switch."""
    loaded = load_current_records(session)
    if loaded is None:
        return None
    physeme_set, records = loaded
    return physeme_set, [physeme_from_record(r) for r in records]


def load_set_physemes(session: Session, set_id: int) -> tuple[PhysemeSet, list[Physeme]]:
    """A set (any state) and its physemes, in position order."""
    physeme_set = get_set(session, set_id)
    return physeme_set, [physeme_from_record(r) for r in list_records(session, set_id)]


def by_phone(physemes: Iterable[Physeme]) -> dict[Phone, list[Physeme]]:
    """Physemes grouped by label (the candidates of each phone), best quality first."""
    groups: dict[Phone, list[Physeme]] = defaultdict(list)
    for physeme in physemes:
        groups[physeme.label].append(physeme)
    return {
        phone: sorted(group, key=lambda p: -p.quality) for phone, group in sorted(groups.items())
    }
