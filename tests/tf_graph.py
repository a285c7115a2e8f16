"""A small numpy interpreter of TensorFlow graph functions, for tests.

It evaluates a ``robotime.teachers.savedmodel.Function`` node by node, each op from its
TensorFlow semantics, so that a hand-written forward pass can be checked against the
graph's own operations. Only the ops the released RGB-stacking specialists use are
implemented. Random ops draw from a numpy generator: the same distributions as
TensorFlow's, not the same streams.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from robotime.teachers.savedmodel import Function, Node


def _strided_slice(x, begin, end, strides, attrs):
    index: list[Any] = []
    for i in range(len(begin)):
        bit = 1 << i
        if attrs.get("ellipsis_mask", 0) & bit:
            index.append(Ellipsis)
        elif attrs.get("new_axis_mask", 0) & bit:
            index.append(None)
        elif attrs.get("shrink_axis_mask", 0) & bit:
            index.append(int(begin[i]))
        else:
            b = None if attrs.get("begin_mask", 0) & bit else int(begin[i])
            e = None if attrs.get("end_mask", 0) & bit else int(end[i])
            index.append(slice(b, e, int(strides[i])))
    return np.asarray(x[tuple(index)])


def _reduce(fn: Callable) -> Callable:
    def op(x, axes, attrs):
        axes = tuple(int(a) for a in np.atleast_1d(axes))
        return fn(x, axis=axes, keepdims=attrs.get("keep_dims", False)).astype(x.dtype) if axes else x
    return op


def _sparse_softmax_xent(logits, labels, attrs):
    shifted = logits - logits.max(axis=-1, keepdims=True)
    log_softmax = shifted - np.log(np.exp(shifted).sum(axis=-1, keepdims=True))
    loss = -np.take_along_axis(log_softmax, labels[:, None].astype(np.int64), axis=-1)[:, 0]
    backprop = np.exp(log_softmax) - np.eye(logits.shape[-1], dtype=logits.dtype)[labels]
    return {"loss": [loss], "backprop": [backprop]}


def _multinomial(rng):
    def op(logits, num_samples, seed, attrs):
        p = np.exp(logits - logits.max(axis=-1, keepdims=True))
        p /= p.sum(axis=-1, keepdims=True)
        draws = [[rng.choice(p.shape[-1], p=row) for _ in range(int(num_samples))] for row in p]
        return np.array(draws, dtype=attrs.get("output_dtype", np.int64))
    return op


def _ops(rng: np.random.Generator) -> dict[str, Callable]:
    """op type -> f(*inputs, attrs) returning an array, a list (one list-valued output)
    or a dict {output arg name: list of arrays}. Saved graphs omit attributes left at
    their defaults, hence the ``attrs.get(name, TensorFlow's default)``."""
    return {
        "Identity": lambda x, a: x,
        "StopGradient": lambda x, a: x,
        "MatMul": lambda x, y, a: (x.T if a.get("transpose_a") else x) @ (y.T if a.get("transpose_b") else y),
        "AddV2": lambda x, y, a: x + y,
        "Sub": lambda x, y, a: x - y,
        "Mul": lambda x, y, a: x * y,
        "RealDiv": lambda x, y, a: x / y,
        "SquaredDifference": lambda x, y, a: np.square(x - y),
        "Maximum": lambda x, y, a: np.maximum(x, y),
        "Minimum": lambda x, y, a: np.minimum(x, y),
        "Neg": lambda x, a: -x,
        "Abs": lambda x, a: np.abs(x),
        "Log": lambda x, a: np.log(x),
        "Tanh": lambda x, a: np.tanh(x),
        "Rsqrt": lambda x, a: (1 / np.sqrt(x)).astype(x.dtype),
        "Softplus": lambda x, a: np.logaddexp(np.zeros_like(x), x),
        "Elu": lambda x, a: np.where(x > 0, x, np.expm1(np.minimum(x, 0))),
        "Mean": _reduce(np.mean),
        "Sum": _reduce(np.sum),
        "Cast": lambda x, a: x.astype(a["DstT"]),
        "Reshape": lambda x, shape, a: x.reshape(tuple(int(s) for s in shape)),
        "ExpandDims": lambda x, dim, a: np.expand_dims(x, int(dim)),
        "Squeeze": lambda x, a: np.squeeze(x, axis=tuple(a.get("squeeze_dims", [])) or None),
        "Transpose": lambda x, perm, a: np.transpose(x, perm),
        "BroadcastTo": lambda x, shape, a: np.broadcast_to(x, tuple(shape)).copy(),
        "BroadcastArgs": lambda s0, s1, a: np.array(np.broadcast_shapes(tuple(s0), tuple(s1)), s0.dtype),
        "Fill": lambda dims, value, a: np.full(tuple(dims), value),
        "ConcatV2": lambda *xs: np.concatenate(xs[:-2], axis=int(xs[-2])),
        "Pack": lambda *xs: np.stack(xs[:-1], axis=xs[-1].get("axis", 0)),
        "Unpack": lambda x, a: list(np.moveaxis(x, a.get("axis", 0), 0)),
        "Split": lambda axis, x, a: np.split(x, a["num_split"], axis=int(axis)),
        "SplitV": lambda x, sizes, axis, a: np.split(x, np.cumsum(sizes)[:-1], axis=int(axis)),
        "StridedSlice": _strided_slice,
        "SparseSoftmaxCrossEntropyWithLogits": _sparse_softmax_xent,
        "RandomUniformInt": lambda shape, lo, hi, a: rng.integers(lo, hi, tuple(shape)).astype(a["Tout"]),
        "StatelessRandomGetKeyCounter": lambda seed, a: {"key": [np.zeros(1, np.uint64)],
                                                          "counter": [np.zeros(2, np.uint64)]},
        "StatelessRandomUniformFullIntV2": lambda shape, key, counter, alg, a: rng.integers(
            np.iinfo(a.get("dtype", np.uint64)).min, np.iinfo(a.get("dtype", np.uint64)).max, tuple(shape),
            dtype=a.get("dtype", np.uint64)),
        "StatelessRandomNormalV2": lambda shape, key, counter, alg, a: rng.standard_normal(
            tuple(shape)).astype(a.get("dtype", np.float32)),
        "StatelessMultinomial": _multinomial(rng),
    }


class GraphInterpreter:
    """Evaluates tensors of one graph function from numpy feeds of its arguments. The
    values of every node evaluated by the last ``run`` stay readable in ``values``."""

    def __init__(self, fn: Function, seed: int = 0):
        self.fn = fn
        self.ops = _ops(np.random.default_rng(seed))
        self.values: dict[str, Any] = {}

    def run(self, feeds: dict[str, np.ndarray], outputs: list[str]) -> list[np.ndarray]:
        """The function's named output args (``fn.returns`` keys) for these argument feeds."""
        self.values = {name: [np.asarray(v)] for name, v in feeds.items()}
        return [self.tensor(self.fn.returns[name]) for name in outputs]

    def tensor(self, ref: str) -> np.ndarray:
        """A tensor by reference: ``arg``, ``node:output_arg:index``."""
        name, *rest = ref.split(":")
        if name not in self.values:
            self.values[name] = self._evaluate(self.fn.nodes[name])
        value = self.values[name]
        if isinstance(value, dict):
            return value[rest[0]][int(rest[1])]
        return value[int(rest[1]) if rest else 0]

    def _evaluate(self, node: Node) -> list[np.ndarray] | dict[str, list[np.ndarray]]:
        if node.op == "Const":
            return [np.asarray(node.attrs["value"])]
        if node.op not in self.ops:
            raise NotImplementedError(f"op {node.op} (node {node.name})")
        inputs = [self.tensor(t) for t in node.inputs if not t.startswith("^")]
        result = self.ops[node.op](*inputs, node.attrs)
        if isinstance(result, dict):
            return result
        return result if isinstance(result, list) else [np.asarray(result)]
