"""Training state files (safetensors + JSON skeleton): nested trees of tensors, arrays, int-keyed dicts,
tuples, None and big ints come back equal, in type, dtype and shape; real optimizer and random-stream states
continue exactly where they were saved; the format header is checked; unsupported leaves are refused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from ufo_core.errors import FormatVersionError
from ufo_core.train.state_io import load_state, save_state


def _assert_same(a: Any, b: Any, where: str = "tree") -> None:
    """Deep equality that also requires the same container and leaf types, dtypes and shapes."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, torch.Tensor):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), f"{where}: {a.dtype}{list(a.shape)}, {b.dtype}{list(b.shape)}"
        assert torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} vs {list(b)}"
        for k in a:
            _assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _round_trip(tmp_path: Path, tree: Any, name: str = "state") -> Any:
    save_state(tmp_path / name, tree)
    return load_state(tmp_path / name)


def test_nested_tree_round_trip(tmp_path: Path) -> None:
    g = torch.Generator().manual_seed(0)
    tree = {
        "f32": torch.randn(3, 4, generator=g),
        "f64": torch.randn(2, generator=g, dtype=torch.float64),
        "bf16": torch.randn(5, generator=g).to(torch.bfloat16),
        "f16": torch.randn(2, 2, generator=g).half(),
        "i64": torch.tensor([-(2**62), 0, 2**62]),
        "i32": torch.arange(6, dtype=torch.int32).reshape(2, 3),
        "u8": torch.tensor([0, 7, 255], dtype=torch.uint8),
        "bool": torch.tensor([[True, False], [False, True]]),
        "scalar": torch.tensor(3.25),
        "empty": torch.zeros(0, 3),
        "noncontiguous": torch.arange(12.0).reshape(3, 4).T,
        "view": torch.arange(10)[2:5],
        "requires_grad": torch.ones(2, requires_grad=True),
        "np_f32": np.linspace(0, 1, 5, dtype=np.float32),
        "np_i64": np.arange(6, dtype=np.int64).reshape(3, 2),
        "np_bool": np.array([True, False, True]),
        "np_u8": np.array([[1, 2], [3, 255]], dtype=np.uint8),
        "nested": {"a": {"b": {"c": [1, 2.5, "x", None, True, (3, torch.ones(1))]}}},
        "tuple": (1, (2, 3), [], {}),
        "none": None,
        "strings": ["", "é", "with \"quotes\""],
        "floats": [0.1, -0.0, 1e300, float("inf"), float("nan")],
        "big": 2**100 + 1,
        "neg_big": -(2**80),
        "int_keys": {0: "zero", 1: {"x": 1}, 10: [torch.zeros(2)]},
        "mixed_keys": {1: "one", "1": "string one", "__dunder": 2},
    }
    out = _round_trip(tmp_path, tree)
    _assert_same({k: v.detach() if isinstance(v, torch.Tensor) else v for k, v in tree.items()}, out)
    assert not out["requires_grad"].requires_grad
    assert out["view"].untyped_storage().nbytes() == 3 * 8  # saved as its own data, not the base it views into


def test_numpy_scalars_become_python_numbers(tmp_path: Path) -> None:
    out = _round_trip(tmp_path, {"a": np.float32(1.5), "b": np.int64(-3), "c": np.bool_(True)})
    _assert_same(out, {"a": 1.5, "b": -3, "c": True})


def test_zero_dimensional_numpy_array_keeps_its_shape(tmp_path: Path) -> None:
    """np.array(x) has shape (): it must not come back as shape (1,)."""
    out = _round_trip(tmp_path, {"x": np.array(3.5), "n": np.array(7, dtype=np.int64)})
    _assert_same(out, {"x": np.array(3.5), "n": np.array(7, dtype=np.int64)})


def test_saved_state_is_a_snapshot(tmp_path: Path) -> None:
    t, a = torch.zeros(3), np.zeros(3)
    save_state(tmp_path / "s", {"t": t, "a": a})
    t += 1
    a += 1
    out = load_state(tmp_path / "s")
    _assert_same(out, {"t": torch.zeros(3), "a": np.zeros(3)})


def _model_and_optimizer(seed: int) -> tuple[torch.nn.Module, torch.optim.Adam]:
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    return model, torch.optim.Adam(model.parameters(), lr=1e-2, betas=(0.8, 0.95), weight_decay=1e-3)


def _train(model: torch.nn.Module, opt: torch.optim.Optimizer, steps: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.randn(16, 4, generator=g)
        opt.zero_grad()
        model(x).square().mean().backward()
        opt.step()


def test_adam_state_round_trip_continues_identically(tmp_path: Path) -> None:
    model, opt = _model_and_optimizer(0)
    _train(model, opt, 5, seed=1)
    save_state(tmp_path / "ckpt", {"model": model.state_dict(), "optim": opt.state_dict()})
    loaded = load_state(tmp_path / "ckpt")
    _assert_same(dict(model.state_dict()), loaded["model"])
    _assert_same(opt.state_dict(), loaded["optim"])  # int-keyed state, tuples (betas), None (foreach), bools

    fresh_model, fresh_opt = _model_and_optimizer(123)  # different initial weights, empty Adam state
    fresh_model.load_state_dict(loaded["model"])
    fresh_opt.load_state_dict(loaded["optim"])
    _train(model, opt, 4, seed=2)
    _train(fresh_model, fresh_opt, 4, seed=2)
    for (name, p), q in zip(model.named_parameters(), fresh_model.parameters(), strict=True):
        assert torch.equal(p, q), name
    _assert_same(opt.state_dict(), fresh_opt.state_dict())


def test_numpy_pcg64_state_continues_the_same_sequence(tmp_path: Path) -> None:
    rng = np.random.default_rng(2024)
    rng.random(17)
    rng.integers(0, 10, size=3)  # leaves a buffered uint32 half-word in some bit generators
    state = rng.bit_generator.state
    assert state["state"]["state"] > 2**64  # a 128-bit integer
    out = _round_trip(tmp_path, {"np_rng": state})
    _assert_same({"np_rng": state}, out)
    restored = np.random.default_rng()
    restored.bit_generator.state = out["np_rng"]
    np.testing.assert_array_equal(restored.random(50), rng.random(50))
    np.testing.assert_array_equal(restored.integers(0, 2**63, size=20), rng.integers(0, 2**63, size=20))


def test_torch_generator_state_continues_the_same_sequence(tmp_path: Path) -> None:
    g = torch.Generator().manual_seed(77)
    torch.randn(9, generator=g)
    out = _round_trip(tmp_path, {"generator": g.get_state(), "global": torch.get_rng_state()})
    assert out["generator"].dtype == torch.uint8
    restored = torch.Generator()
    restored.set_state(out["generator"])
    assert torch.equal(torch.randn(100, generator=restored), torch.randn(100, generator=g))


def test_load_to_device_string(tmp_path: Path) -> None:
    save_state(tmp_path / "s", {"t": torch.ones(2)})
    assert load_state(tmp_path / "s", "cpu")["t"].device == torch.device("cpu")
    assert load_state(tmp_path / "s", torch.device("cpu"))["t"].device == torch.device("cpu")


def _tamper(path: Path, **fields: Any) -> None:
    header = json.loads(path.read_text())
    header.update(fields)
    path.write_text(json.dumps(header))


@pytest.mark.parametrize("fields", [{"format_version": 2}, {"format_version": 0}, {"format_version": None},
                                    {"format": "export"}, {"format": None}])
def test_format_header_is_checked(tmp_path: Path, fields: dict[str, Any]) -> None:
    save_state(tmp_path / "s", {"t": torch.ones(1)})
    load_state(tmp_path / "s")  # untampered: fine
    _tamper(tmp_path / "s.json", **fields)
    with pytest.raises(FormatVersionError):
        load_state(tmp_path / "s")


def test_header_stamp(tmp_path: Path) -> None:
    save_state(tmp_path / "s", {"t": torch.ones(1)})
    header = json.loads((tmp_path / "s.json").read_text())
    assert header["format"] == "checkpoint" and header["format_version"] == 1
    assert (tmp_path / "s.safetensors").is_file()


class _Opaque:
    pass


@pytest.mark.parametrize("leaf", [{1, 2}, _Opaque(), b"bytes", 1 + 2j, torch.nn.Linear(1, 1)])
def test_unsupported_leaf_types_raise_type_error(tmp_path: Path, leaf: Any) -> None:
    with pytest.raises(TypeError):
        save_state(tmp_path / "s", {"ok": 1, "nested": [{"bad": leaf}]})
