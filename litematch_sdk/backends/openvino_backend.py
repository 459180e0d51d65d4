"""The OpenVINO backend: the exported LiteMatch graph compiled for the CPU, in f32 unless bf16 is asked for.

OpenVINO reads the same ``.onnx`` file as onnxruntime, unchanged, with its metadata (one source
of truth). ``precision="auto"`` compiles f32 on every CPU (`AUTO_PRECISION`): bf16 runs 2-2.8x faster
where the CPU has it natively (AMX / AVX512-BF16) but misses the 0.02 px accuracy contract on the
shipped weights (`litematch_sdk.core.precision.BF16_MEASURED`), and no f32 island OpenVINO lets a graph
keep brought it under the contract with a speed gain left (README, Benchmarks). ``"bf16"`` is opt-in:
``INFERENCE_PRECISION_HINT=bf16`` where native, and every result's ``precision_note`` says what it
costs. A forced ``"bf16"`` on a CPU without native bf16 compiles f32 with a `PrecisionFallbackWarning`
on every CPU class: the hint is set to f32 explicitly, because OpenVINO would otherwise accept bf16 on
some CPUs (Skylake-SP) and emulate it, several times slower than f32, without a word. The precision
reported (``describe()``, and so every result's metadata) is the one read back from the compiled
model. Compiled blobs are cached under ``<home>/openvino/<graph sha256>/`` (`litematch_sdk.io.cache`),
verified before each use, so a second process starts fast. Each thread gets its own infer request, so
one backend serves many threads. Imports neither torch nor (until a backend is built) openvino.
"""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from ..core.caller import warn
from ..core.hardware import env_threads
from ..core.precision import auto_choice, precision_note
from . import PRECISIONS, BackendError, GraphLoadError, check_precision
from .graph_facts import first_line, graph_facts, run_error

DEVICE = "CPU"
#: OpenVINO's binding initialises pybind11's numpy API once per process, on the first call that
#: converts an array, inside a C++ static guard that then takes the GIL: two threads' first
#: ``infer`` calls deadlock (one holds the GIL waiting for the guard, the other the guard waiting
#: for the GIL). So until one inference has finished in this process, inferences run one at a time.
_FIRST_INFER = threading.Lock()
_numpy_ready = False
INSTALL = "pip install 'litematch-sdk[openvino]' (or pip install openvino)"
#: What ``precision="auto"`` compiles where `litematch_sdk.core.precision.AUTO_BY_CPU_CLASS` names no float one.
AUTO_PRECISION = "f32"


class PrecisionFallbackWarning(UserWarning):
    """OpenVINO compiled the graph in another precision than the one asked for (the CPU lacks it natively)."""


def import_openvino() -> Any:
    """The openvino module, or a clear error naming the extra that installs it."""
    try:
        import openvino
    except ImportError:
        raise BackendError(f"the openvino backend needs OpenVINO, which is not installed: {INSTALL}, or use "
                           "backend='onnxruntime' or 'torch'") from None
    return openvino


_CORE: list[Any] = []
_CORE_LOCK = threading.Lock()


def shared_core() -> Any:
    """The process's one ``openvino.Core``: OpenVINO shares plugins only within a Core ("the recommended
    way is to have a single Core instance per application"), so every backend and bench use this one."""
    ov = import_openvino()           # each time: a clear error when openvino is (made) unimportable
    with _CORE_LOCK:
        if not _CORE:
            _CORE.append(ov.Core())
        return _CORE[0]


def has_openvino() -> bool:
    import importlib.util

    return importlib.util.find_spec("openvino") is not None


def native_bf16(core: Any) -> bool:
    """Whether the CPU computes bf16 natively (OpenVINO's BF16 optimisation capability)."""
    return "BF16" in core.get_property(DEVICE, "OPTIMIZATION_CAPABILITIES")


def resolve_precision(precision: str) -> str:
    """`precision` with "auto" made concrete: this CPU class's float choice (`AUTO_BY_CPU_CLASS`) where
    that is OpenVINO, else `AUTO_PRECISION` (f32)."""
    precision = check_precision(precision, PRECISIONS, "the openvino backend")
    if precision != "auto":
        return precision
    choice = auto_choice()
    return choice.precision if choice.backend == "openvino" and choice.precision in PRECISIONS else AUTO_PRECISION


def fastest_precision(core: Any) -> str:
    """The fastest float precision OpenVINO computes here, accuracy aside: bf16 where native, else f32
    (what the speed benchmarks time beside `AUTO_PRECISION`)."""
    return "bf16" if native_bf16(core) else "f32"


def compile_hint(core: Any, precision: str) -> str:
    """The INFERENCE_PRECISION_HINT to compile concrete `precision` with: f32 for bf16 where it is not
    native (OpenVINO would emulate it on some CPUs, slower than f32), else `precision` itself."""
    return "f32" if precision == "bf16" and not native_bf16(core) else precision


def compiled_precision(compiled: Any) -> str:
    """The inference precision OpenVINO compiled `compiled` (a CompiledModel) in, read back from it."""
    return compiled.get_property("INFERENCE_PRECISION_HINT").to_string()


class OpenVinoBackend:
    """Runs the LiteMatch graph at `path` with OpenVINO on the CPU.

    `precision` is "auto", "bf16", "f16" or "f32"; `threads` sets OpenVINO's inference threads
    (default: its own choice). `cache_dir` is where compiled blobs are kept: True (default) means
    ``<home>/openvino/<graph sha256>/``, None disables the cache.
    """

    def __init__(self, path: str | Path, precision: str = "auto", threads: int | None = None,
                 cache_dir: Path | bool | None = True):
        core = shared_core()
        self.path = Path(path)
        if not self.path.is_file():
            raise BackendError(f"ONNX graph not found: {self.path}; check the path or export one with "
                               "`litematch export`")
        if threads is not None and threads < 1:
            raise BackendError(f"threads must be >= 1, got {threads}")
        threads = env_threads() if threads is None else threads            # OpenVINO ignores OMP_NUM_THREADS
        asked = resolve_precision(precision)
        model = _read(core, self.path)
        facts = graph_facts(_metadata(model), self.path, [i.get_any_name() for i in model.inputs],
                            [o.get_any_name() for o in model.outputs])
        self.meta = facts.meta
        self.pad_multiple, self.min_side, self.fixed_size = facts.pad_multiple, facts.min_side, facts.fixed_size
        self.max_batch = facts.batch
        self._inputs = facts.input_names
        config = {"INFERENCE_PRECISION_HINT": compile_hint(core, asked), "PERFORMANCE_HINT": "LATENCY"}
        if threads is not None:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        if cache_dir is True:
            from ..io.cache import openvino_cache_dir, sha256_of

            cache_dir = openvino_cache_dir(sha256_of(self.path))
        self.cache_dir = cache_dir or None
        self.compiled = _compile(core, model, config, self.cache_dir, self.path)
        self._outputs = [self.compiled.output(name) for name in facts.output_names]
        self.precision = compiled_precision(self.compiled)
        if self.precision != asked:
            why = ("this CPU has no native bf16 (AMX-BF16 / AVX512-BF16), where emulated bf16 is slower than f32"
                   if asked == "bf16" else "this CPU lacks it")
            warn(f"OpenVINO compiled {self.path.name} in {self.precision}, not the {asked} asked for ({why})",
                 PrecisionFallbackWarning)
        self._local = threading.local()
        # read once: get_property waits for a running inference to end, and describe() is called per result
        self._threads = int(self.compiled.get_property("INFERENCE_NUM_THREADS"))

    def _request(self) -> Any:
        request = getattr(self._local, "request", None)
        if request is None:
            request = self._local.request = self.compiled.create_infer_request()
        return request

    def run(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        global _numpy_ready
        if _numpy_ready:
            return self._infer(left, right)
        with _FIRST_INFER:                    # see _FIRST_INFER: the first call of the process runs alone
            out = self._infer(left, right)
            _numpy_ready = True
        return out

    def _infer(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        request = self._request()
        try:
            result = request.infer({self._inputs[0]: left, self._inputs[1]: right})
        except Exception as e:       # OpenVINO raises RuntimeError (and friends) for shapes it cannot run
            raise run_error(e, "OpenVINO", self.path, left) from None
        disp, conf = (np.array(result[o], dtype=np.float32, copy=True) for o in self._outputs)
        return disp, conf

    def describe(self) -> dict[str, Any]:
        out = {"backend": "openvino", "device": "cpu", "providers": None, "precision": self.precision,
               "threads": self._threads, "graph": str(self.path),
               "dynamic": self.fixed_size is None,
               **{k: self.meta.get(k) for k in ("variant", "iters", "weights_sha256", "random_init")}}
        note = precision_note("openvino", self.precision)
        return out if note is None else {**out, "precision_note": note}


def _read(core: Any, path: Path) -> Any:
    try:
        return core.read_model(str(path))
    except Exception as e:           # OpenVINO's frontend errors are RuntimeErrors with long traces
        raise GraphLoadError(f"OpenVINO cannot load {path} ({first_line(e)}); the file is corrupt or not an ONNX "
                             "graph: export it again with `litematch export`") from None


def _metadata(model: Any) -> dict[str, Any]:
    """The graph's LiteMatch metadata: OpenVINO keeps ONNX metadata_props under rt_info["framework"]."""
    from ..core.onnx_meta import read_metadata

    info = model.get_rt_info()
    props = info["framework"] if "framework" in info else {}
    return read_metadata({k: v.astype(str) for k, v in props.items()})


def _compile(core: Any, model: Any, config: dict[str, Any], cache: Path | None, path: Path) -> Any:
    """Compile `model`, through the verified blob cache `cache` when given."""
    if cache is None:
        return _compile_once(core, model, config, path)
    from ..io.cache import blobs_problem, discard, record_blobs, warn_discarded

    why = blobs_problem(cache)
    if why is not None:
        warn_discarded("OpenVINO compiled model", cache, why, "compiling the graph again")
        discard(cache)
    had_blobs = cache.is_dir() and any(cache.iterdir())
    cache.mkdir(parents=True, exist_ok=True)
    try:
        compiled = _compile_once(core, model, {**config, "CACHE_DIR": str(cache)}, path)
    except BackendError as e:
        if not had_blobs:
            raise
        warn_discarded("OpenVINO compiled model", cache, f"OpenVINO could not load it ({e})",
                       "compiling the graph again")
        discard(cache)
        compiled = _compile_once(core, model, {**config, "CACHE_DIR": str(cache)}, path)
    record_blobs(cache)
    return compiled


def _compile_once(core: Any, model: Any, config: dict[str, Any], path: Path) -> Any:
    try:
        return core.compile_model(model, DEVICE, config)
    except Exception as e:
        raise BackendError(f"OpenVINO could not compile {path} for the CPU ({first_line(e)}); "
                           "use backend='onnxruntime' or 'torch'") from None


def preflight(device: str) -> None:
    import_openvino()


def open_graph(path: Path, request: Any) -> OpenVinoBackend:
    """The registry's opener: `request` is a `registry.GraphRequest`."""
    return OpenVinoBackend(path, request.precision, request.threads)
