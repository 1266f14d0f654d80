"""CDR bytes of the graph's messages, encoded and decoded without rosidl message objects.

The graph's streams (``/joint_states``, every ``/servo/<c>/effort_command``, ``/clock``, and the
chunked ``/servo/reference``, ``/servo/applied_effort`` and internals) are published and taken as
these bytes through raw subscriptions and byte publishing. On the wire they are the standard
``sensor_msgs/JointState``, ``trajectory_msgs/JointTrajectory`` and ``rosgraph_msgs/Clock``
(little-endian plain CDR, XCDR1, as Fast DDS and rosbags write it), so every ROS tool decodes
them. No rclpy import: the codec is tested byte for byte against rclpy's ``serialize_message`` /
``deserialize_message`` and against rosbags.

Layout of a JointState (offsets after the 4-byte encapsulation header; padding is zeros)::

    int32 sec, uint32 nanosec                     header.stamp
    uint32 n, n bytes (with NUL)                  header.frame_id
    uint32 count, count x (align 4, uint32 n, n bytes)   name
    align 4, uint32 count, align 8, count x float64      position, velocity, effort

The decoder reads what it needs and ignores trailing bytes (rclpy's ``serialize_message`` may
append some; a raw subscription and this encoder give exact sizes).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from servo_sil.ros.stamps import NANOSECONDS

#: Encapsulation header: CDR, little endian, no options.
ENCAPSULATION = b"\x00\x01\x00\x00"
_HEADER = len(ENCAPSULATION)

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


#: ``decode(data) -> (stamp_ns, *values)``, or None for bytes of another layout.
ScalarDecoder = Callable[[bytes], "tuple[Any, ...] | None"]


class CdrError(ValueError):
    """Bytes that are not a CDR message of the expected type."""


class JointStateData(NamedTuple):
    """The fields of a ``sensor_msgs/JointState``; ``stamp_ns`` in integer nanoseconds."""

    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


def _pad(offset: int, alignment: int) -> int:
    """Padding bytes that align ``offset`` (counted after the encapsulation header)."""
    return -offset % alignment


def _split_stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(stamp_ns, NANOSECONDS)
    return sec, nanosec


class FixedFields:
    """Reads a message of a fixed layout through its ``struct``: the fields of ``unpack_from``
    are the encapsulation, sec, nanosec, then each constant piece followed by its doubles (and
    maybe a constant tail); :meth:`decode` checks the constant pieces and picks the doubles."""

    def __init__(self, layout: struct.Struct, pieces: Sequence[bytes], counts: Sequence[int]):
        self._unpack = layout.unpack_from
        self._size = layout.size
        checks = [(0, ENCAPSULATION)]
        values: list[int] = []
        index = 3
        for piece, count in zip(pieces, counts, strict=False):
            checks.append((index, piece))
            values.extend(range(index + 1, index + 1 + count))
            index += 1 + count
        for piece in pieces[len(counts) :]:  # a constant tail after the last doubles
            checks.append((index, piece))
            index += 1
        self._checks = tuple(checks)
        self._values = (
            operator.itemgetter(*values) if len(values) > 1 else _one_of(values[0] if values else 0)
        )
        self._empty = not values

    def decode(self, data: bytes | memoryview) -> tuple[int, tuple[float, ...]] | None:
        """``(stamp_ns, every double in order)`` of ``data``, or None if not of this layout."""
        if len(data) < self._size:
            return None
        fields = self._unpack(data)
        for index, piece in self._checks:
            if fields[index] != piece:
                return None
        return fields[1] * NANOSECONDS + fields[2], () if self._empty else self._values(fields)


def _one_of(index: int) -> Any:
    return lambda fields: (fields[index],)


class JointStateLayout:
    """Encoder of JointState messages with a fixed ``frame_id``, joint names and array lengths.

    Everything but the stamp and the doubles is fixed, so an encode is a single ``struct.pack``.

    Parameters
    ----------
    frame_id : str
        ``header.frame_id``.
    names : sequence of str
        ``name``.
    positions, velocities, efforts : int
        Lengths of the three arrays.
    """

    def __init__(
        self,
        frame_id: str,
        names: Sequence[str],
        positions: int,
        velocities: int,
        efforts: int,
    ) -> None:
        self.counts = (positions, velocities, efforts)
        padding: list[int] = []
        offset = 8  # after the stamp (offsets count from the end of the encapsulation header)

        def pad(alignment: int) -> bytes:
            nonlocal offset
            n = _pad(offset, alignment)
            padding.extend(range(_HEADER + offset, _HEADER + offset + n))
            offset += n
            return b"\x00" * n

        def u32(value: int) -> bytes:
            nonlocal offset
            data = pad(4) + _U32.pack(value)
            offset += 4
            return data

        def string(text: str) -> bytes:
            nonlocal offset
            data = text.encode() + b"\x00"
            head = u32(len(data))
            offset += len(data)
            return head + data

        fmt = ["<4siI"]
        fixed: list[bytes] = []
        piece = string(frame_id) + u32(len(names))
        for name in names:
            piece += string(name)
        for count in self.counts:
            piece += u32(count)
            if count:
                piece += pad(8)
            fmt.append(f"{len(piece)}s{count}d")
            fixed.append(piece)
            piece = b""
            offset += 8 * count
        self._struct = struct.Struct("".join(fmt))
        self._fixed = fixed
        self._fields = FixedFields(self._struct, fixed, self.counts)
        #: Size of an encoded message, bytes.
        self.size = _HEADER + offset
        #: Offsets of the alignment padding bytes (zeros here; other writers may leave garbage).
        self.padding: tuple[int, ...] = tuple(padding)

    def encode(
        self,
        stamp_ns: int,
        position: Sequence[float] = (),
        velocity: Sequence[float] = (),
        effort: Sequence[float] = (),
    ) -> bytes:
        """The CDR bytes of one message (arrays of the layout's lengths)."""
        sec, nanosec = _split_stamp(stamp_ns)
        a, b, c = self._fixed
        return self._struct.pack(
            ENCAPSULATION, sec, nanosec, a, *position, b, *velocity, c, *effort
        )

    def decode(self, data: bytes | memoryview) -> tuple[int, tuple[float, ...]] | None:
        """``(stamp_ns, position + velocity + effort)`` if ``data`` has this layout, else None.

        Fast path for the hot loop (one ``unpack_from``, the fixed pieces compared); a message
        of another layout (another writer's padding, other names or lengths) gives None and the
        caller falls back to :func:`decode_joint_state`.
        """
        return self._fields.decode(data)

    def scalar_codec(self) -> tuple[Callable[..., bytes], ScalarDecoder]:
        """``(encode, decode)`` for a layout whose arrays hold one value or none, the hot loop's
        messages: ``encode(stamp_ns, *values)`` and ``decode(data) -> (stamp_ns, *values)`` or
        None when ``data`` has another layout (no tuple per array, no loop: one ``pack`` or
        ``unpack_from`` and three comparisons)."""
        pack, unpack, size = self._struct.pack, self._struct.unpack_from, self._struct.size
        a, b, c = self._fixed
        if self.counts == (1, 1, 1):

            def encode3(stamp_ns: int, x: float, v: float, u: float) -> bytes:
                sec, nanosec = divmod(stamp_ns, NANOSECONDS)
                return pack(ENCAPSULATION, sec, nanosec, a, x, b, v, c, u)

            def decode3(data: bytes) -> tuple[int, float, float, float] | None:
                if len(data) < size:
                    return None
                e, sec, nanosec, a_, x, b_, v, c_, u = unpack(data)
                if a_ != a or b_ != b or c_ != c or e != ENCAPSULATION:
                    return None
                return sec * NANOSECONDS + nanosec, x, v, u

            return encode3, decode3
        if self.counts == (0, 0, 1):

            def encode1(stamp_ns: int, u: float) -> bytes:
                sec, nanosec = divmod(stamp_ns, NANOSECONDS)
                return pack(ENCAPSULATION, sec, nanosec, a, b, c, u)

            def decode1(data: bytes) -> tuple[int, float] | None:
                if len(data) < size:
                    return None
                e, sec, nanosec, a_, b_, c_, u = unpack(data)
                if a_ != a or b_ != b or c_ != c or e != ENCAPSULATION:
                    return None
                return sec * NANOSECONDS + nanosec, u

            return encode1, decode1
        raise ValueError(f"no scalar codec for arrays of lengths {self.counts}")


class _Template:
    """Builds a fixed CDR layout: constant bytes (with their alignment) and float64 slots."""

    def __init__(self) -> None:
        self.offset = 8  # after the stamp (offsets count from the end of the encapsulation header)
        self.fmt = ["<4siI"]
        self.pieces: list[bytes] = []
        self._piece = b""

    def pad(self, alignment: int) -> None:
        n = _pad(self.offset, alignment)
        self._piece += b"\x00" * n
        self.offset += n

    def u32(self, value: int) -> None:
        self.pad(4)
        self._piece += _U32.pack(value)
        self.offset += 4

    def i32_u32(self, first: int, second: int) -> None:
        self.pad(4)
        self._piece += _STAMP.pack(first, second)
        self.offset += 8

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.u32(len(data))
        self._piece += data
        self.offset += len(data)

    def doubles(self, count: int) -> None:
        """A ``float64[]`` whose ``count`` values are given at encode time."""
        self.u32(count)
        if count:
            self.pad(8)
            self.fmt.append(f"{len(self._piece)}s{count}d")
            self.pieces.append(self._piece)
            self._piece = b""
            self.offset += 8 * count

    def build(self) -> tuple[struct.Struct, tuple[bytes, ...], int]:
        """The struct (encapsulation, sec, nanosec, then pieces and values in turn), the constant
        pieces and the encoded size."""
        self.fmt.append(f"{len(self._piece)}s")
        self.pieces.append(self._piece)
        return struct.Struct("".join(self.fmt)), tuple(self.pieces), _HEADER + self.offset


class TrajectoryLayout:
    """Encoder of ``trajectory_msgs/JointTrajectory`` messages of a fixed shape.

    The secondary streams of the graph travel in chunks of samples, one point per sample (as
    the reference does): everything but the header stamp and the doubles is fixed, so an encode
    is a single ``struct.pack``.

    Parameters
    ----------
    frame_id : str
        ``header.frame_id``.
    joint_names : sequence of str
        ``joint_names``.
    offsets_ns : sequence of int
        Each point's ``time_from_start`` (its offset from the header stamp), ns.
    positions, velocities, accelerations, efforts : int
        Lengths of each point's four arrays.
    """

    def __init__(
        self,
        frame_id: str,
        joint_names: Sequence[str],
        offsets_ns: Sequence[int],
        positions: int = 0,
        velocities: int = 0,
        efforts: int = 0,
        accelerations: int = 0,
    ) -> None:
        template = _Template()
        template.string(frame_id)
        template.u32(len(joint_names))
        for name in joint_names:
            template.string(name)
        template.u32(len(offsets_ns))
        self.counts = (positions, velocities, accelerations, efforts)
        for offset in offsets_ns:
            for count in self.counts:
                template.doubles(count)
            template.i32_u32(*_split_stamp(offset))
        self._struct, self._pieces, self.size = template.build()
        self.points = len(offsets_ns)
        #: Values per point, in the order positions, velocities, accelerations, efforts.
        self.values_per_point = sum(self.counts)
        self._slots = [count for _ in offsets_ns for count in self.counts if count]
        self._fields = FixedFields(self._struct, self._pieces, self._slots)
        # The struct's arguments from [encapsulation, sec, nanosec, *pieces, *values]: each
        # piece in turn followed by its values, in one C call.
        order = [0, 1, 2]
        value = 3 + len(self._pieces)
        for piece, count in enumerate(self._slots):
            order.append(3 + piece)
            order.extend(range(value, value + count))
            value += count
        order.append(3 + len(self._pieces) - 1)
        self._interleave = operator.itemgetter(*order)

    def decode(self, data: bytes | memoryview) -> tuple[int, tuple[float, ...]] | None:
        """``(stamp_ns, values)`` (as :meth:`encode` takes them) if ``data`` has this layout,
        else None (decode it with :func:`decode_trajectory`)."""
        return self._fields.decode(data)

    def encode(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """The CDR bytes of one message; ``values``: every point's arrays in turn, flattened."""
        sec, nanosec = _split_stamp(stamp_ns)
        return self._struct.pack(
            *self._interleave([ENCAPSULATION, sec, nanosec, *self._pieces, *values])
        )


def encode_joint_state(
    stamp_ns: int,
    frame_id: str = "",
    name: Sequence[str] = (),
    position: Sequence[float] = (),
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> bytes:
    """CDR bytes of any JointState (see :class:`JointStateLayout` for repeated messages)."""
    layout = JointStateLayout(frame_id, name, len(position), len(velocity), len(effort))
    return layout.encode(stamp_ns, position, velocity, effort)


def _read_u32(data: bytes | memoryview, offset: int) -> tuple[int, int]:
    offset += _pad(offset - _HEADER, 4)
    try:
        (value,) = _U32.unpack_from(data, offset)
    except struct.error:
        raise CdrError("JointState CDR ends early") from None
    return value, offset + 4


def _read_string(data: bytes | memoryview, offset: int) -> tuple[str, int]:
    length, offset = _read_u32(data, offset)
    end = offset + length
    if length == 0 or end > len(data):
        raise CdrError("JointState CDR: bad string length")
    try:
        return bytes(data[offset : end - 1]).decode(), end
    except UnicodeDecodeError:
        raise CdrError("JointState CDR: a string is not UTF-8") from None


def _read_doubles(data: bytes | memoryview, offset: int) -> tuple[tuple[float, ...], int]:
    count, offset = _read_u32(data, offset)
    if count:
        offset += _pad(offset - _HEADER, 8)
    end = offset + 8 * count
    if end > len(data):
        raise CdrError("JointState CDR: array runs past the end")
    return struct.unpack_from(f"<{count}d", data, offset), end


def _check_header(data: bytes | memoryview) -> None:
    if len(data) < _HEADER + 8 or bytes(data[:2]) != ENCAPSULATION[:2]:
        raise CdrError("not little-endian plain CDR (encapsulation 00 01)")


def _read_header_and_names(data: bytes | memoryview) -> tuple[int, str, tuple[str, ...], int]:
    """``header`` (stamp ns, frame_id) and the string sequence after it (JointState ``name``,
    JointTrajectory ``joint_names``), and the offset after them."""
    _check_header(data)
    sec, nanosec = _STAMP.unpack_from(data, _HEADER)
    frame_id, offset = _read_string(data, _HEADER + 8)
    count, offset = _read_u32(data, offset)
    names = []
    for _ in range(count):
        name, offset = _read_string(data, offset)
        names.append(name)
    return sec * NANOSECONDS + nanosec, frame_id, tuple(names), offset


def decode_joint_state(data: bytes | memoryview) -> JointStateData:
    """Every field of a JointState from its CDR bytes (trailing bytes are ignored)."""
    stamp_ns, frame_id, names, offset = _read_header_and_names(data)
    position, offset = _read_doubles(data, offset)
    velocity, offset = _read_doubles(data, offset)
    effort, offset = _read_doubles(data, offset)
    return JointStateData(stamp_ns, frame_id, names, position, velocity, effort)


class TrajectoryData(NamedTuple):
    """The fields of a ``trajectory_msgs/JointTrajectory``: per point its ``time_from_start``
    (ns) and its positions, velocities, accelerations and effort."""

    stamp_ns: int
    frame_id: str
    joint_names: tuple[str, ...]
    points: tuple[
        tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]], ...
    ]


def decode_trajectory(data: bytes | memoryview) -> TrajectoryData:
    """Every field of a JointTrajectory from its CDR bytes (trailing bytes are ignored)."""
    stamp_ns, frame_id, names, offset = _read_header_and_names(data)
    count, offset = _read_u32(data, offset)
    if count > len(data):
        raise CdrError("JointTrajectory CDR: bad point count")
    points = []
    for _ in range(count):
        positions, offset = _read_doubles(data, offset)
        velocities, offset = _read_doubles(data, offset)
        accelerations, offset = _read_doubles(data, offset)
        effort, offset = _read_doubles(data, offset)
        offset += _pad(offset - _HEADER, 4)
        try:
            t_sec, t_nanosec = _STAMP.unpack_from(data, offset)
        except struct.error:
            raise CdrError("JointTrajectory CDR ends early") from None
        offset += 8
        points.append(
            (t_sec * NANOSECONDS + t_nanosec, positions, velocities, accelerations, effort)
        )
    return TrajectoryData(stamp_ns, frame_id, names, tuple(points))


def stamp_of(data: bytes | memoryview) -> int:
    """``header.stamp`` in nanoseconds of a JointState (or any message that starts with a
    ``std_msgs/Header`` or a ``builtin_interfaces/Time``, such as ``rosgraph_msgs/Clock``)."""
    _check_header(data)
    sec, nanosec = _STAMP.unpack_from(data, _HEADER)
    return sec * NANOSECONDS + nanosec


_CLOCK = struct.Struct("<4siI")


def encode_clock(stamp_ns: int) -> bytes:
    """CDR bytes of a ``rosgraph_msgs/Clock``."""
    return _CLOCK.pack(ENCAPSULATION, *_split_stamp(stamp_ns))


def decode_clock(data: bytes | memoryview) -> int:
    """Nanoseconds of a ``rosgraph_msgs/Clock`` from its CDR bytes."""
    return stamp_of(data)
