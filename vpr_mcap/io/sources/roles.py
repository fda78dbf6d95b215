"""Which topic plays which role in a drive, found from the topics' types and named by the user when ambiguous.

Roles: ``image`` (the camera), ``camera_info`` (its calibration), ``lidar`` (the scans the submap is built from),
``pose`` (the vehicle's 6-DoF pose: a pose topic, or the transform tree when there is none), ``fix`` (satellite
fixes), ``imu``; every transforms topic is read as the tree. For each role, in order:

1. a topic the user named (``--topic ROLE=TOPIC``, a ``[topics]`` table) must exist and be of a type the role takes;
2. the topics of a type the role takes are its candidates (never the ``/vpr/*`` topics annotate writes, nor a
   topic without messages, nor a depth camera for ``image``);
3. one candidate is taken; of several, the one vpr-mcap's own files use for the role (``/stereo/centre/image``,
   ...), or for ``camera_info`` the one beside the image (``/camera/camera_info`` for ``/camera/image_raw``);
   otherwise the choice is the user's: one line lists the candidates and names the option.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum

from vpr_mcap.contract import (
    TOPIC_CAMERA_INFO,
    TOPIC_IMAGE,
    TOPIC_INS_FIX,
    TOPIC_INS_POSE,
    TOPIC_LMS_FRONT,
    VPR_PREFIX,
)
from vpr_mcap.io.sources.catalog import TopicInfo
from vpr_mcap.io.sources.records import Kind


class Role(StrEnum):
    IMAGE = "image"
    CAMERA_INFO = "camera_info"
    LIDAR = "lidar"
    POSE = "pose"
    FIX = "fix"
    IMU = "imu"


ROLE_KINDS = {Role.IMAGE: Kind.IMAGE, Role.CAMERA_INFO: Kind.CALIBRATION, Role.LIDAR: Kind.CLOUD, Role.POSE: Kind.POSE,
              Role.FIX: Kind.FIX, Role.IMU: Kind.IMU}
# the topic vpr-mcap's own files use for a role: preferred among several candidates
NATIVE_TOPICS = {Role.IMAGE: TOPIC_IMAGE, Role.CAMERA_INFO: TOPIC_CAMERA_INFO, Role.LIDAR: TOPIC_LMS_FRONT,
                 Role.POSE: TOPIC_INS_POSE, Role.FIX: TOPIC_INS_FIX}
ROLE_NAMES = ", ".join(r.value for r in Role)
# SyncConfig keys of configurations recorded before the roles (annotate's and view's readers of old files), and the
# role each named ("": none)
OLD_SYNC_TOPICS = {"image_topic": "image", "calibration_topic": "camera_info", "lidar_topic": "lidar",
                   "pose_topic": "pose", "tf_static_topic": ""}


class AmbiguousRole(ValueError):
    """Several topics fit a role and none is preferred: the user names one (the message says how)."""


@dataclass(frozen=True)
class RoleChoice:
    """The topic taken for a role (None: the drive has none) and why, in words (``vpr-mcap info`` shows it)."""

    role: Role
    topic: str | None
    why: str
    from_transforms: bool = False  # pose only: the vehicle's pose is read from the transform tree


@dataclass(frozen=True)
class Roles:
    """The role of each topic of a drive, and the transforms topics (``static``: the latched ones)."""

    choices: Mapping[Role, RoleChoice]
    transforms: tuple[str, ...]
    static: frozenset[str]

    def topic(self, role: Role) -> str | None:
        return self.choices[role].topic

    def __getitem__(self, role: Role) -> RoleChoice:
        return self.choices[role]

    @property
    def pose_from_transforms(self) -> bool:
        return self.choices[Role.POSE].from_transforms

    @property
    def topics(self) -> list[str]:
        """Every topic a synchronised read needs: the transforms, then each role's (none twice)."""
        chosen = [c.topic for c in self.choices.values() if c.topic is not None and not c.from_transforms]
        return list(dict.fromkeys([*self.transforms, *chosen]))

    def as_dict(self) -> dict[str, str]:
        """Role -> topic ("" for none), the transforms comma-separated: what a run records."""
        out = {r.value: c.topic or "" for r, c in self.choices.items()}
        return {**out, "transforms": ",".join(self.transforms)}


def parse_topic_option(values: list[str]) -> dict[str, str]:
    """``["image=/cam/image_raw", ...]`` -> ``{"image": "/cam/image_raw"}``; a ``ValueError`` for a value without
    ``=``, an unknown role, an empty topic or a role given twice."""
    out: dict[str, str] = {}
    for value in values:
        role, sep, topic = value.partition("=")
        role, topic = role.strip(), topic.strip()
        if not sep or not topic:
            raise ValueError(f"--topic takes ROLE=TOPIC (roles: {ROLE_NAMES}), not {value!r}")
        check_roles({role: topic})
        if role in out:
            raise ValueError(f"--topic {role} given twice ({out[role]}, {topic})")
        out[role] = topic
    return out


def check_roles(topics: Mapping[str, str]) -> None:
    """A ``ValueError`` naming a role that is not one (what a ``[topics]`` table or ``--topic`` may hold)."""
    for role, topic in topics.items():
        if role not in Role.__members__.values():
            raise ValueError(f"unknown role {role!r} (roles: {ROLE_NAMES})")
        if not topic:
            raise ValueError(f"the topic of role {role!r} is empty")


def _listing(topics: list[TopicInfo]) -> str:
    return ", ".join(f"{t.name} ({t.type_name}, {t.messages} messages)" for t in topics)


def _namespace(topic: str) -> str:
    return topic.rstrip("/").rsplit("/", 1)[0]


def _named(role: Role, topic: str, info: Mapping[str, TopicInfo]) -> RoleChoice:
    """The user's topic for ``role``, checked (a ``ValueError`` for one the drive lacks or of the wrong type)."""
    found = info.get(topic)
    if found is None:
        known = ", ".join(info) or "none"
        raise ValueError(f"--topic {role}={topic}: the drive has no topic {topic} (topics: {known})")
    if role == Role.POSE and found.kind == Kind.TRANSFORMS:
        return RoleChoice(role, topic, "named (--topic): the vehicle's pose from the transform tree", True)
    if found.kind != ROLE_KINDS[role]:
        what = f"a {found.kind.value} type" if found.kind else "a type no role takes"
        raise ValueError(f"--topic {role}={topic}: {topic} carries {found.type_name or 'messages without a schema'}, "
                         f"{what}; the {role} role takes {ROLE_KINDS[role].value} messages")
    return RoleChoice(role, topic, "named (--topic)")


def _candidates(role: Role, info: Mapping[str, TopicInfo], is_depth: Callable[[str], bool]) -> list[TopicInfo]:
    found = [t for t in info.values() if t.kind == ROLE_KINDS[role] and t.messages > 0
             and not t.name.startswith(VPR_PREFIX)]
    if role == Role.IMAGE and len(found) > 1:  # a depth camera beside the colour one is no candidate; a lone depth
        found = [t for t in found if not is_depth(t.name)]  # topic is refused by annotate's preflight (one read less)
    return found


def _choose(role: Role, found: list[TopicInfo], chosen: Mapping[Role, RoleChoice]) -> RoleChoice:
    if not found:
        return RoleChoice(role, None, f"no topic of a type the {role} role takes")
    if len(found) == 1:
        return RoleChoice(role, found[0].name, f"the one {found[0].type_name} topic")
    names = [t.name for t in found]
    if NATIVE_TOPICS.get(role) in names:
        others = ", ".join(n for n in names if n != NATIVE_TOPICS[role])
        return RoleChoice(role, NATIVE_TOPICS[role], f"the topic vpr-mcap writes it on (also: {others})")
    image = chosen.get(Role.IMAGE)
    if role == Role.CAMERA_INFO and image is not None and image.topic is not None:
        beside = [n for n in names if _namespace(n) == _namespace(image.topic)]
        if len(beside) == 1:
            return RoleChoice(role, beside[0], f"beside the image topic {image.topic}")
    raise AmbiguousRole(f"{len(found)} topics fit the {role} role: {_listing(found)}; choose one with "
                        f"--topic {role}=TOPIC (or a [topics] table in --config)")


def choose_roles(info: Mapping[str, TopicInfo], named: Mapping[str, str] | None = None,
                 is_depth: Callable[[str], bool] = lambda _topic: False, strict: bool = True) -> Roles:
    """The roles of a drive's topics (``named``: the user's choices by role name). ``is_depth(topic)`` says
    whether an image topic holds depth images (read from its first message by the caller). An
    :class:`AmbiguousRole` or ``ValueError`` says what the user must decide or correct, in one line; with
    ``strict`` false an ambiguous role, or one on a topic of several types, is left without a topic, its choice
    saying why (what ``info`` shows)."""
    named = dict(named or {})
    check_roles(named)
    mixed = [t for t in info.values() if t.mixed and t.kind is not None]
    choices: dict[Role, RoleChoice] = {}
    for role in Role:
        if role.value in named:
            choices[role] = _named(role, named[role.value], info)
            continue
        try:
            choices[role] = _choose(role, _candidates(role, info, is_depth), choices)
        except AmbiguousRole as exc:
            if strict:
                raise
            choices[role] = RoleChoice(role, None, str(exc))
    transforms = tuple(t.name for t in info.values() if t.kind == Kind.TRANSFORMS and t.messages > 0
                       and not t.name.startswith(VPR_PREFIX))
    static = frozenset(t for t in transforms if info[t].static)
    pose = choices[Role.POSE]
    if pose.topic is None and any(t not in static for t in transforms):
        moving = ", ".join(t for t in transforms if t not in static)
        choices[Role.POSE] = RoleChoice(Role.POSE, moving.split(", ")[0], f"no pose topic: the vehicle's pose from "
                                        f"the moving transforms ({moving})", True)
    for t in mixed:
        for role, choice in list(choices.items()):
            if choice.topic == t.name:
                types = ", ".join(f"{ct.schema_name or '(no schema)'} ({ct.message_encoding})" for ct in t.types)
                why = f"{t.name} carries messages of {len(t.types)} types ({types}): it cannot be read as one topic"
                if strict:
                    raise ValueError(why)
                choices[role] = RoleChoice(role, None, why)  # left without a topic, as an ambiguous role is
    return Roles(choices, transforms, static)
