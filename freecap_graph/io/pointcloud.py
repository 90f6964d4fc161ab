"""Read and write LiDAR point clouds: ``.pcd`` (pypcd4), ``.ply`` (plyfile), ``.npy``/``.npz``,
KITTI ``.bin`` (float32 x y z intensity records).

Every reader returns ``(N, 3) float32`` x, y, z in the file's units (the project expects
metres in the LiDAR frame). Other per-point fields (intensity, ring, colour) are ignored.
Points with a NaN or inf coordinate (the "no return" marker of organised clouds) are
dropped and counted; the count is logged and returned by ``read_point_cloud_with_count``.
"""

from __future__ import annotations

import logging
import struct
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from freecap_graph.io.errors import InputError

logger = logging.getLogger(__name__)

SUPPORTED_SUFFIXES = (".pcd", ".ply", ".npy", ".npz", ".bin")
NPZ_KEY = "points"
KITTI_BIN_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
_XYZ = ("x", "y", "z")
#: LZF (PCD binary_compressed) expands at most ~88x (a 3-byte back-reference copies up to
#: 264 bytes): a header whose data would unpack to more than this ratio is corrupt
_LZF_MAX_RATIO = 100


class LoadedPointCloud(NamedTuple):
    """A point cloud as read from disk.

    Attributes:
        points: (N, 3) float32 finite x, y, z.
        num_dropped_nonfinite: how many points of the file had a NaN/inf coordinate (in
            float32) and were dropped.
    """

    points: np.ndarray
    num_dropped_nonfinite: int


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in SUPPORTED_SUFFIXES:
        raise InputError(path, "extension", f"unsupported {path.suffix!r}; expected one of "
                                            f"{', '.join(SUPPORTED_SUFFIXES)}")
    return s


def _as_xyz(path: Path, field: str, arr: np.ndarray) -> np.ndarray:
    if arr.dtype.kind not in "fiu":
        raise InputError(path, field, f"expected a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise InputError(path, field, f"expected shape (N, 3) (or (N, C>=3), x y z first), "
                                      f"got {arr.shape}")
    with np.errstate(over="ignore", invalid="ignore"):  # beyond float32 range -> inf
        return np.ascontiguousarray(arr[:, :3], dtype=np.float32)


# --- format readers: each returns (N, 3) float32, non-finite rows still in --------------

def _pcd_header(fp) -> list[str]:
    """The header lines of a PCD file as pypcd4 reads them (up to DATA, at most 10)."""
    lines: list[str] = []
    for bline in fp:
        line = bline.decode("utf-8").strip()
        if line and not line.startswith("#"):
            lines.append(line)
            if line.startswith("DATA") or len(lines) >= 10:
                break
    return lines


def _check_pcd_size(path: Path, fp, md) -> None:
    """Refuse a header whose POINTS do not fit the data section (before pypcd4 allocates
    them: ``POINTS 99999999999`` would ask for a terabyte)."""
    import pypcd4

    body = path.stat().st_size - fp.tell()
    size = md.build_dtype().itemsize
    need = int(md.points) * size
    if md.data == pypcd4.Encoding.BINARY and need > body:
        if body % size:
            raise InputError(path, "data", "corrupt or truncated PCD (data section is truncated "
                                           "(not a whole number of points))")
        raise InputError(path, "data", f"truncated: header says POINTS {md.points}, data "
                                       f"holds {body // size} ({md.data.value})")
    if md.data == pypcd4.Encoding.BINARY_COMPRESSED and md.points > 0 and body >= 8:
        compressed, unpacked = struct.unpack("II", fp.read(8))
        if unpacked != need or unpacked > _LZF_MAX_RATIO * max(compressed, 1) + 1024:
            raise InputError(path, "POINTS", f"header says {md.points} points ({need} bytes) "
                                             f"but the compressed data ({compressed} bytes) "
                                             f"unpacks to {unpacked} bytes")


def _read_pcd(path: Path) -> np.ndarray:
    import pypcd4

    try:
        with open(path, "rb") as fp:
            _check_pcd_size(path, fp, pypcd4.MetaData.parse_header(_pcd_header(fp)))
            fp.seek(0)
            pc = pypcd4.PointCloud.from_fileobj(fp)
    except InputError:
        raise
    except UnicodeDecodeError:
        raise InputError(path, "header", "not a PCD file (header is not text)") from None
    except (ValueError, RuntimeError, struct.error, KeyError, IndexError, TypeError) as e:
        # pydantic.ValidationError is a ValueError: a missing/invalid header field.
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if "multiple of element size" in msg:
            msg = "data section is truncated (not a whole number of points)"
        raise InputError(path, "data", f"corrupt or truncated PCD ({msg})") from None
    md = pc.metadata
    missing = [f for f in _XYZ if f not in md.fields]
    if missing:
        raise InputError(path, "FIELDS", f"missing {', '.join(missing)} (file has "
                                         f"{' '.join(md.fields)})")
    for f in _XYZ:
        if md.count[md.fields.index(f)] != 1:
            raise InputError(path, "COUNT", f"field {f} must have COUNT 1")
    if md.width * md.height != md.points:
        raise InputError(path, "POINTS", f"POINTS {md.points} != WIDTH {md.width} x HEIGHT "
                                         f"{md.height}")
    data = np.atleast_1d(pc.pc_data)
    if data.shape[0] != md.points:
        raise InputError(path, "data", f"truncated: header says POINTS {md.points}, data "
                                       f"holds {data.shape[0]} ({md.data.value})")
    if md.points == 0:
        return np.empty((0, 3), np.float32)
    return _as_xyz(path, "data", np.stack([data[f] for f in _XYZ], axis=1))


def _check_ply_ascii_counts(path: Path) -> None:
    """Refuse an ascii PLY whose element counts exceed its lines (before plyfile allocates
    them: ``element vertex 99999999999`` would ask for a terabyte)."""
    data = path.read_bytes()
    head, sep, body = data.partition(b"end_header")
    if not sep or b"format ascii" not in head:
        return  # binary (plyfile checks its size) or no header (plyfile says so)
    total = 0
    for line in head.splitlines():
        tok = line.split()
        if len(tok) == 3 and tok[0] == b"element" and tok[2].isdigit():
            total += int(tok[2])
    lines = body.count(b"\n")
    if total > lines:
        raise InputError(path, "data", f"corrupt or truncated PLY (early end-of-file: the "
                                       f"header says {total} elements, the data holds {lines} "
                                       "lines)")


def _read_ply(path: Path) -> np.ndarray:
    import plyfile

    _check_ply_ascii_counts(path)
    try:
        ply = plyfile.PlyData.read(str(path))
    except plyfile.PlyParseError as e:
        raise InputError(path, "data", f"corrupt or truncated PLY ({e})") from None
    except (ValueError, UnicodeDecodeError, EOFError, struct.error, IndexError) as e:
        raise InputError(path, "data", f"corrupt or truncated PLY ({e})") from None
    names = [el.name for el in ply.elements]
    if "vertex" not in names:
        raise InputError(path, "vertex", f"no 'vertex' element (file has {names})")
    v = ply["vertex"].data
    have = v.dtype.names or ()
    missing = [f for f in _XYZ if f not in have]
    if missing:
        raise InputError(path, "vertex", f"missing properties {', '.join(missing)} (has "
                                         f"{', '.join(have)})")
    if len(v) == 0:
        return np.empty((0, 3), np.float32)
    return _as_xyz(path, "vertex", np.stack([np.asarray(v[f]) for f in _XYZ], axis=1))


def _read_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, OSError, SyntaxError, tokenize.TokenError) as e:
        raise InputError(path, "data", f"corrupt or truncated .npy ({e})") from None
    except MemoryError:  # numpy allocates the header's shape before reading the data
        raise InputError(path, "data", "corrupt .npy: its header claims an array larger "
                                       "than memory") from None
    if not isinstance(arr, np.ndarray):
        raise InputError(path, "data", "not a .npy array file")
    return _as_xyz(path, "array", arr)


def _read_npz(path: Path) -> np.ndarray:
    try:
        with np.load(path, allow_pickle=False) as z:
            if NPZ_KEY not in z.files:
                raise InputError(path, NPZ_KEY, f"missing array (file has {sorted(z.files)})")
            arr = z[NPZ_KEY]
    except InputError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, EOFError, OSError, KeyError,
            SyntaxError, tokenize.TokenError) as e:  # a header numpy cannot parse
        raise InputError(path, "data", f"corrupt or truncated .npz ({e})") from None
    except MemoryError:  # numpy allocates the header's shape before reading the data
        raise InputError(path, "data", "corrupt .npz: an array header claims an array "
                                       "larger than memory") from None
    return _as_xyz(path, NPZ_KEY, arr)


def _read_bin(path: Path) -> np.ndarray:
    size = path.stat().st_size
    if size % KITTI_BIN_DTYPE.itemsize:
        raise InputError(path, "data", f"size {size} bytes is not a whole number of KITTI "
                                       f"records (float32 x y z intensity, "
                                       f"{KITTI_BIN_DTYPE.itemsize} bytes each)")
    rec = np.fromfile(path, dtype=KITTI_BIN_DTYPE)
    return np.stack([rec[f] for f in _XYZ], axis=1)


_READERS = {".pcd": _read_pcd, ".ply": _read_ply, ".npy": _read_npy, ".npz": _read_npz,
            ".bin": _read_bin}


def read_point_cloud_with_count(path: str | Path) -> LoadedPointCloud:
    """Read a point cloud and report how many non-finite points were dropped.

    Args:
        path: a ``.pcd`` (ascii, binary or binary_compressed), ``.ply`` (ascii or binary),
            ``.npy`` ((N, 3) or (N, C>=3) array, x y z first), ``.npz`` (array under key
            ``points``) or KITTI ``.bin`` (little-endian float32 x y z intensity records)
            file. Pickled arrays are refused.

    Returns:
        The finite points as (N, 3) float32 and the number of dropped points.

    Raises:
        InputError: missing file, unknown extension, truncated or corrupt data, missing
            x/y/z fields, wrong array shape or dtype.
    """
    p = Path(path)
    suffix = _suffix(p)
    if not p.is_file():
        raise InputError(p, "path", "file not found")
    xyz = _READERS[suffix](p)
    finite = np.all(np.isfinite(xyz), axis=1)
    dropped = int(xyz.shape[0] - np.count_nonzero(finite))
    if dropped:
        logger.info("%s: dropped %d of %d points with NaN/inf coordinates", p, dropped,
                    xyz.shape[0])
        xyz = xyz[finite]
    return LoadedPointCloud(xyz, dropped)


def read_point_cloud(path: str | Path) -> np.ndarray:
    """Read a point cloud as (N, 3) float32, dropping (and logging) NaN/inf points.

    See ``read_point_cloud_with_count`` for the formats and errors.
    """
    return read_point_cloud_with_count(path).points


def write_point_cloud(path: str | Path, points: np.ndarray, *, binary: bool = True) -> None:
    """Write (N, 3) points as float32 to ``.pcd``, ``.ply``, ``.npy``, ``.npz`` or ``.bin``.

    Args:
        path: output file; the extension picks the format.
        points: (N, 3) array, converted to float32. Non-finite values are written as is.
        binary: for ``.pcd`` and ``.ply``, binary (default) or ascii data. A KITTI ``.bin``
            is always binary, with intensity 0.
    """
    p = Path(path)
    suffix = _suffix(p)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {pts.shape}")
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    if suffix == ".pcd":
        import pypcd4

        enc = pypcd4.Encoding.BINARY if binary else pypcd4.Encoding.ASCII
        pypcd4.PointCloud.from_xyz_points(pts).save(p, encoding=enc)
    elif suffix == ".ply":
        import plyfile

        v = np.empty(pts.shape[0], dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        v["x"], v["y"], v["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        el = plyfile.PlyElement.describe(v, "vertex")
        plyfile.PlyData([el], text=not binary).write(str(p))
    elif suffix == ".npy":
        np.save(p, pts, allow_pickle=False)
    elif suffix == ".bin":
        rec = np.zeros(pts.shape[0], dtype=KITTI_BIN_DTYPE)
        rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        rec.tofile(p)
    else:
        np.savez(p, **{NPZ_KEY: pts})
