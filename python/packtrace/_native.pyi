"""Type stubs of the compiled extension module (python/src/lib.rs)."""

from typing import Optional, Tuple, final

import numpy as np
import numpy.typing as npt

__all__ = ["Scene", "SceneError", "__version__", "answers_header"]

__version__: str

class SceneError(ValueError):
    """A scene or mesh that does not parse."""

    path: str
    line: Optional[int]
    column: Optional[int]

@final
class Scene:
    @staticmethod
    def load(
        path: str,
        steps: Optional[int] = None,
        refine: bool = False,
        threads: int = 0,
        direct: bool = False,
    ) -> Scene: ...
    @staticmethod
    def from_mesh(
        vertices: npt.NDArray[np.float32], faces: npt.NDArray[np.int32], threads: int = 0
    ) -> Scene: ...
    @property
    def triangles(self) -> int: ...
    def _trace(
        self, rays: npt.NDArray[np.float32], threads: int = 0
    ) -> Tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.int32],
    ]: ...
    def trace_file(
        self, rays: str, hits: str, threads: int = 0, occluded: bool = False
    ) -> Tuple[int, int, float, float, float]: ...
    def _trace_rows(
        self, rays: str, out: str, start: int, stop: int, threads: int = 0,
        occluded: bool = False,
    ) -> int: ...
    def occluded(self, rays: npt.NDArray[np.float32], threads: int = 0) -> npt.NDArray[np.uint8]: ...
    def render(
        self,
        width: Optional[int] = None,
        height: Optional[int] = None,
        spp: Optional[int] = None,
        depth: Optional[int] = None,
        threads: int = 0,
    ) -> npt.NDArray[np.float32]: ...

def answers_header(n: int, occluded: bool = False) -> bytes: ...
