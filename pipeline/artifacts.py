"""The pipeline's artifact kinds and atomic writes: ``smplicit.formats.fileio``, which the library
shares (the runner, the cache and the stages import them from here)."""

from smplicit.formats.fileio import (
    JPEG_QUALITY,
    KINDS,
    ArtifactError,
    ArtifactKind,
    atomic_write_bytes,
    atomic_write_folder,
    bundle_sha256,
    check_bundle_name,
    get_kind,
    read_artifact,
    read_folder,
    register_kind,
    sha256_bytes,
    sha256_file,
    write_artifact,
)

__all__ = ["JPEG_QUALITY", "KINDS", "ArtifactError", "ArtifactKind", "atomic_write_bytes",
           "atomic_write_folder", "bundle_sha256", "check_bundle_name", "get_kind",
           "read_artifact", "read_folder", "register_kind", "sha256_bytes", "sha256_file",
           "write_artifact"]
