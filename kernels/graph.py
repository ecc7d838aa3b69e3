"""Mesh-graph ops for graph convolutions: gather, scatter-add, GCN aggregation, and ``GraphConv``.

Every op keeps both directions free of contended atomics by working from a sort of the index
tensor (``segment_plan``, built on the device once per index tensor and cached):

* ``gather_rows`` reads ``x[index]`` row-parallel; its backward sums, for each source row, the
  output rows that read it (a segmented sum over the sorted index), with no atomics.
* ``scatter_add_rows`` is that segmented sum; its backward is a gather.
* ``gcn_aggregate`` multiplies by the symmetric matrix ``D^-1/2 (A + I) D^-1/2``; one thread per
  (node, feature) walks the node's half-edges in CSR order. The matrix is symmetric, so the
  feature gradient is the same kernel on the cotangent; edge-coefficient gradients are per-edge dot
  products. The normalisation itself (degrees, coefficients) is a few length-E torch ops, run once
  per edges tensor when there are no edge weights (the coefficients are then constants).
  Unweighted, on the CPU, it is instead one torch sparse CSR product with that matrix
  (:func:`normalised_adjacency`, built once per edges tensor): Warp's CPU kernels run on one thread,
  torch's sparse product on all of torch's, and it is several times faster than the row kernel even
  on one.

Feature tensors are ``[N, *]``: trailing dimensions are flattened into one feature axis.
"""

import math
import warnings
from typing import NamedTuple

import torch
import warp as wp
from torch.autograd.function import once_differentiable

from . import checks
from ._index_plans import PLANS, checked_index_range, segment_plan
from .bridge import fresh_empty, launch_tensors, per_scalar


@wp.func
def half_edge(edges: wp.array2d[wp.int32], h: int):
    """Edge row and far end of half-edge ``h``: ``h < E`` runs ``edges[h, 0] → edges[h, 1]``, ``h ≥ E`` back."""
    num_edges = edges.shape[0]
    if h >= num_edges:
        return h - num_edges, edges[h - num_edges, 0]
    return h, edges[h, 1]


class _GraphKernels(NamedTuple):
    """The graph-op kernels of one scalar type."""

    gather: wp.Kernel
    segment_sum: wp.Kernel
    sym_spmm: wp.Kernel
    sym_spmm_rows: wp.Kernel
    edge_dots: wp.Kernel
    row_dots: wp.Kernel


def _make_kernels(s: type) -> _GraphKernels:
    zero = s(0.0)

    @wp.kernel(enable_backward=False, module="unique")
    def gather(
        x: wp.array2d[s],  # [N, D]
        index: wp.array[wp.int32],  # [M]
        out: wp.array2d[s],  # [M, D]
    ):
        m, d = wp.tid()
        out[m, d] = x[index[m], d]

    @wp.kernel(enable_backward=False, module="unique")
    def segment_sum(
        src: wp.array2d[s],  # [M, D]
        order: wp.array[wp.int32],  # [M] rows of src sorted by destination
        offsets: wp.array[wp.int32],  # [N + 1]
        out: wp.array2d[s],  # [N, D]
    ):
        n, d = wp.tid()
        acc = zero
        for o in range(offsets[n], offsets[n + 1]):
            acc += src[order[o], d]
        out[n, d] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def sym_spmm(
        x: wp.array2d[s],  # [N, D]
        self_coef: wp.array[s],  # [N]
        edge_coef: wp.array[s],  # [E]
        edges: wp.array2d[wp.int32],  # [E, 2]
        order: wp.array[wp.int32],  # [2E] half-edges sorted by source
        offsets: wp.array[wp.int32],  # [N + 1]
        out: wp.array2d[s],  # [N, D]
    ):
        i, d = wp.tid()
        acc = self_coef[i] * x[i, d]
        for o in range(offsets[i], offsets[i + 1]):
            e, j = half_edge(edges, order[o])
            acc += edge_coef[e] * x[j, d]
        out[i, d] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def sym_spmm_rows(
        x: wp.array2d[s],  # [N, D]
        self_coef: wp.array[s],  # [N]
        edge_coef: wp.array[s],  # [E]
        edges: wp.array2d[wp.int32],  # [E, 2]
        order: wp.array[wp.int32],  # [2E] half-edges sorted by source
        offsets: wp.array[wp.int32],  # [N + 1]
        out: wp.array2d[s],  # [N, D]
    ):
        # The same sums as sym_spmm, one thread per row: the CPU backend runs threads one after the
        # other, so decoding each half-edge once per row (not once per row and feature) and walking
        # rows contiguously is what makes it fast there. The additions come in the same order.
        i = wp.tid()
        c = self_coef[i]
        for d in range(x.shape[1]):
            out[i, d] = c * x[i, d]
        for o in range(offsets[i], offsets[i + 1]):
            e, j = half_edge(edges, order[o])
            w = edge_coef[e]
            for d in range(x.shape[1]):
                out[i, d] = out[i, d] + w * x[j, d]

    @wp.kernel(enable_backward=False, module="unique")
    def edge_dots(
        x: wp.array2d[s],
        v_out: wp.array2d[s],
        edges: wp.array2d[wp.int32],
        v_edge_coef: wp.array[s],  # [E]
    ):
        e = wp.tid()
        a = edges[e, 0]
        b = edges[e, 1]
        acc = zero
        for d in range(x.shape[1]):
            acc += v_out[a, d] * x[b, d] + v_out[b, d] * x[a, d]
        v_edge_coef[e] = acc

    @wp.kernel(enable_backward=False, module="unique")
    def row_dots(
        x: wp.array2d[s],
        v_out: wp.array2d[s],
        v_self_coef: wp.array[s],  # [N]
    ):
        i = wp.tid()
        acc = zero
        for d in range(x.shape[1]):
            acc += v_out[i, d] * x[i, d]
        v_self_coef[i] = acc

    return _GraphKernels(
        gather=gather,
        segment_sum=segment_sum,
        sym_spmm=sym_spmm,
        sym_spmm_rows=sym_spmm_rows,
        edge_dots=edge_dots,
        row_dots=row_dots,
    )


_kernels = per_scalar(_make_kernels)


def _gather(x: torch.Tensor, index32: torch.Tensor) -> torch.Tensor:
    out = torch.empty((index32.shape[0], x.shape[1]), dtype=x.dtype, device=x.device)
    launch_tensors(_kernels(x.dtype).gather, out.shape, [x, index32, out], x.device)
    return out


def _segment_sum(src: torch.Tensor, order: torch.Tensor, offsets: torch.Tensor, num_nodes: int) -> torch.Tensor:
    out = torch.empty((num_nodes, src.shape[1]), dtype=src.dtype, device=src.device)
    launch_tensors(_kernels(src.dtype).segment_sum, out.shape, [src, order, offsets, out], src.device)
    return out


#: How ``gcn_aggregate`` multiplies: None picks per device (CUDA: the Warp kernel with one thread per
#: row and feature, coalesced over features; CPU: the CSR product of :func:`normalised_adjacency`
#: without edge weights, else the Warp kernel with one thread per row); "rows" or "features" forces
#: that Warp layout, "csr" the CSR product wherever there are no edge weights (the tests run every
#: choice on every device).
SPMM_LAYOUT: str | None = None


def _spmm(x, self_coef, edge_coef, edges32, order, offsets) -> torch.Tensor:
    out = fresh_empty(x)
    rows = SPMM_LAYOUT == "rows" or (SPMM_LAYOUT in (None, "csr") and x.device.type == "cpu")
    kern = _kernels(x.dtype)
    launch_tensors(
        kern.sym_spmm_rows if rows else kern.sym_spmm,
        x.shape[:1] if rows else x.shape,
        [x, self_coef, edge_coef, edges32, order, offsets, out],
        x.device,
    )
    return out


class _GatherRows(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, index32, num_nodes):
        ctx.index32, ctx.num_nodes = index32, num_nodes
        return _gather(x.contiguous(), index32)

    @staticmethod
    @once_differentiable
    def backward(ctx, v_out):
        order, offsets = segment_plan(ctx.index32, ctx.num_nodes)
        return _segment_sum(v_out.contiguous(), order, offsets, ctx.num_nodes), None, None


class _ScatterAddRows(torch.autograd.Function):
    @staticmethod
    def forward(ctx, src, index32, num_nodes):
        ctx.index32 = index32
        order, offsets = segment_plan(index32, num_nodes)
        return _segment_sum(src.contiguous(), order, offsets, num_nodes)

    @staticmethod
    @once_differentiable
    def backward(ctx, v_out):
        return _gather(v_out.contiguous(), ctx.index32), None, None


class _SymSpmm(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, self_coef, edge_coef, edges32, order, offsets):
        x, self_coef, edge_coef = x.contiguous(), self_coef.contiguous(), edge_coef.contiguous()
        ctx.save_for_backward(x, self_coef, edge_coef)
        ctx.structure = (edges32, order, offsets)
        return _spmm(x, self_coef, edge_coef, edges32, order, offsets)

    @staticmethod
    @once_differentiable
    def backward(ctx, v_out):
        x, self_coef, edge_coef = ctx.saved_tensors
        edges32, order, offsets = ctx.structure
        v_out = v_out.contiguous()
        want_x, want_self, want_edge = ctx.needs_input_grad[:3]
        v_x = v_self = v_edge = None
        kern = _kernels(x.dtype)
        if want_x:
            v_x = _spmm(v_out, self_coef, edge_coef, edges32, order, offsets)
        if want_self:
            v_self = fresh_empty(self_coef)
            launch_tensors(kern.row_dots, x.shape[0], [x, v_out, v_self], x.device)
        if want_edge:
            v_edge = fresh_empty(edge_coef)
            launch_tensors(kern.edge_dots, edge_coef.shape[0], [x, v_out, edges32, v_edge], x.device)
        return v_x, v_self, v_edge, None, None, None


class _SymCsrProduct(torch.autograd.Function):
    """``Â x`` with a constant symmetric sparse CSR ``Â``: the cotangent's product is the same one."""

    @staticmethod
    def forward(ctx, x, adjacency):
        ctx.adjacency = adjacency
        return adjacency @ x

    @staticmethod
    @once_differentiable
    def backward(ctx, v_out):
        return ctx.adjacency @ v_out.contiguous(), None


def _rows(name: str, x: torch.Tensor) -> torch.Tensor:
    checks.tensor(name, x, checks.FLOATS)
    if x.dim() == 0:
        raise ValueError(f"{name}: expected a tensor of shape [N, *], got a scalar")
    return x.reshape(x.shape[0], math.prod(x.shape[1:]))


def _index(name: str, index: torch.Tensor, upper: int, what: str) -> torch.Tensor:
    checks.tensor(name, index, checks.INTS)
    checks.Shapes().check(name, index, ("M",))
    checked_index_range(name, index, upper, what)
    return PLANS.get("int32", index, (), lambda: index.to(torch.int32).contiguous())


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[index]`` along the first dimension, differentiable w.r.t. ``x``.

    Args:
        x: ``[N, *]`` float32/float64 features.
        index: ``[M]`` int32/int64 row indices in ``[0, N)``, same device as ``x``; its range is
            checked once per index tensor.

    Returns:
        ``[M, *]``, same dtype and device as ``x``.
    """
    rows = _rows("x", x)
    checks.same_device("x", x, index=index)
    index32 = _index("index", index, x.shape[0], "rows in x")
    out = _GatherRows.apply(rows, index32, x.shape[0])
    return out.reshape(index.shape[0], *x.shape[1:])


def scatter_add_rows(src: torch.Tensor, index: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Sum the rows of ``src`` into ``num_nodes`` rows: ``out[index[m]] += src[m]``.

    Args:
        src: ``[M, *]`` float32/float64 rows.
        index: ``[M]`` int32/int64 destination rows in ``[0, num_nodes)``; its range is checked once
            per index tensor.
        num_nodes: number of output rows; rows nothing is added to are zero.

    Returns:
        ``[num_nodes, *]``, differentiable w.r.t. ``src``.
    """
    rows = _rows("src", src)
    checks.same_device("src", src, index=index)
    if not isinstance(num_nodes, int) or isinstance(num_nodes, bool) or num_nodes < 0:
        raise ValueError(f"num_nodes: expected a non-negative int, got {num_nodes!r}")
    checks.Shapes(M=src.shape[0]).check("index", index, ("M",))
    index32 = _index("index", index, num_nodes, "output rows (num_nodes)")
    out = _ScatterAddRows.apply(rows, index32, num_nodes)
    return out.reshape(num_nodes, *src.shape[1:])


def _half_edge_plan(edges: torch.Tensor, num_nodes: int):
    """Validated int32 edges, their endpoints as int64, and the CSR of half-edges by source."""

    def build():
        checks.index_range("edges", edges, num_nodes, "nodes in x")
        loops = int((edges[:, 0] == edges[:, 1]).sum()) if edges.numel() else 0
        if loops:
            raise ValueError(f"edges: expected no self-loops (gcn_aggregate adds the identity), found {loops}")
        edges32 = edges.to(torch.int32).contiguous()
        order, offsets = segment_plan(torch.cat([edges32[:, 0], edges32[:, 1]]), num_nodes)
        return edges32, edges[:, 0].long(), edges[:, 1].long(), order, offsets

    return PLANS.get("half_edges", edges, (num_nodes,), build)


def _coefficients(weight: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, num_nodes: int):
    """``Â``'s diagonal ``1 / D`` ``[N]`` and its edge entries ``w_ij (D_i D_j)^-1/2`` ``[E]`` for edge
    weights ``[E]`` between nodes ``src`` and ``dst`` (int64 ``[E]``); differentiable w.r.t. ``weight``."""
    degree = torch.ones(num_nodes, dtype=weight.dtype, device=weight.device)
    degree = degree.index_add(0, src, weight).index_add(0, dst, weight)
    inv_sqrt = degree.rsqrt()
    # The edge product before 1 / D: the autograd engine runs the later-made node first, so this order
    # fixes the order in which the weights' and degrees' gradient terms are summed (bit for bit).
    edge_coef = weight * inv_sqrt[src] * inv_sqrt[dst]
    return 1.0 / degree, edge_coef


def _unit_coefficients(edges: torch.Tensor, num_nodes: int, dtype: torch.dtype, src, dst):
    """:func:`_coefficients` of unit weights, built once per edges tensor and dtype: constants (no
    gradient), so an unweighted aggregation costs one launch a direction and no torch ops around it."""

    def build():
        return _coefficients(torch.ones(edges.shape[0], dtype=dtype, device=edges.device), src, dst, num_nodes)

    return PLANS.get("unit_coefficients", edges, (num_nodes, dtype), build)


def sparse_csr(matrix: torch.Tensor) -> torch.Tensor:
    """``matrix`` (dense or sparse COO) as a sparse CSR tensor, without torch's warning that its CSR
    layout is beta (products with it are not)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Sparse CSR tensor support is in beta", UserWarning)
        return matrix.to_sparse_csr()


def normalised_adjacency(edges: torch.Tensor, num_nodes: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """:func:`gcn_aggregate`'s matrix ``Â = D^-1/2 (A + I) D^-1/2`` with unit edge weights, as a sparse CSR
    tensor ``[N, N]`` (columns sorted in each row): ``Â @ x`` is ``gcn_aggregate(x, edges)``.

    Args:
        edges: ``[E, 2]`` int32/int64 undirected edges in ``[0, num_nodes)``, no self-loops (as for
            :func:`gcn_aggregate`; duplicate rows add up). Built once per edges tensor and cached (an
            in-place change to ``edges`` builds it again); treat the result as read-only.
        num_nodes: ``N``.
        dtype: float32/float64, the values' dtype.

    Returns:
        ``[N, N]`` sparse CSR, on the device of ``edges``; constant (no gradient).
    """
    checks.tensor("edges", edges, checks.INTS)
    checks.Shapes().check("edges", edges, ("E", 2))
    if not isinstance(num_nodes, int) or isinstance(num_nodes, bool) or num_nodes < 0:
        raise ValueError(f"num_nodes: expected a non-negative int, got {num_nodes!r}")
    if dtype not in checks.FLOATS:
        raise TypeError(f"dtype: expected one of {checks.FLOATS}, got {dtype}")
    _, src, dst, _, _ = _half_edge_plan(edges, num_nodes)

    def build() -> torch.Tensor:
        self_coef, coef = _unit_coefficients(edges, num_nodes, dtype, src, dst)
        diagonal = torch.arange(num_nodes, device=edges.device)
        index = torch.stack([torch.cat([src, dst, diagonal]), torch.cat([dst, src, diagonal])])
        values = torch.cat([coef, coef, self_coef])
        coo = torch.sparse_coo_tensor(index, values, (num_nodes, num_nodes), check_invariants=True)
        return sparse_csr(coo.coalesce())

    return PLANS.get("normalised_adjacency", edges, (num_nodes, dtype), build)


def gcn_aggregate(
    x: torch.Tensor,
    edges: torch.Tensor,
    edge_weight: torch.Tensor | None = None,
    *,
    check_values: bool = True,
) -> torch.Tensor:
    """Kipf & Welling's normalised aggregation ``D^-1/2 (A + I) D^-1/2 x``.

    ``A`` is symmetric: each row ``(i, j)`` of ``edges`` adds its weight to ``A[i, j]`` and
    ``A[j, i]`` (duplicate rows add up), and ``D = diag(1 + Σ_j A[i, j])`` counts the self-loop.
    Isolated nodes keep their features.

    Args:
        x: ``[N, *]`` float32/float64 node features.
        edges: ``[E, 2]`` int32/int64 undirected edges in ``[0, N)``, no self-loops (the identity is
            added here), e.g. from :func:`edges_from_faces`. Checked once per edges tensor.
        edge_weight: ``[E]`` non-negative weights (default 1), differentiable; same dtype as ``x``.
        check_values: check that ``edge_weight`` is finite and non-negative (a device sync).

    Returns:
        ``[N, *]``, differentiable w.r.t. ``x`` and ``edge_weight``.
    """
    rows = _rows("x", x)
    checks.tensor("edges", edges, checks.INTS)
    checks.same_device("x", x, edges=edges, edge_weight=edge_weight)
    shapes = checks.Shapes()
    shapes.check("edges", edges, ("E", 2))
    num_nodes = x.shape[0]
    if edge_weight is not None:
        checks.tensor("edge_weight", edge_weight, checks.FLOATS)
        checks.same_dtype("x", x, edge_weight=edge_weight)
        shapes.check("edge_weight", edge_weight, ("E",))
    if check_values and edge_weight is not None:
        checks.finite("edge_weight", edge_weight)
        if edges.shape[0] and float(edge_weight.detach().min()) < 0:
            raise ValueError("edge_weight: expected non-negative weights (they enter D^-1/2)")

    edges32, src, dst, order, offsets = _half_edge_plan(edges, num_nodes)
    csr = SPMM_LAYOUT == "csr" or (SPMM_LAYOUT is None and x.device.type == "cpu")
    if edge_weight is None and csr:
        adjacency = normalised_adjacency(edges, num_nodes, x.dtype)
        return _SymCsrProduct.apply(rows.contiguous(), adjacency).reshape(x.shape)
    if edge_weight is None:
        self_coef, edge_coef = _unit_coefficients(edges, num_nodes, x.dtype, src, dst)
    else:
        self_coef, edge_coef = _coefficients(edge_weight, src, dst, num_nodes)
    out = _SymSpmm.apply(rows, self_coef, edge_coef, edges32, order, offsets)
    return out.reshape(x.shape)


def edges_from_faces(faces: torch.Tensor) -> torch.Tensor:
    """The undirected edges of a triangle mesh, each once as ``(i, j)`` with ``i < j``, sorted.

    Args:
        faces: ``[F, 3]`` int32/int64 vertex indices (non-negative); degenerate edges are dropped.

    Returns:
        ``[E, 2]`` int64 on the device of ``faces``.
    """
    checks.tensor("faces", faces, checks.INTS)
    checks.Shapes().check("faces", faces, ("F", 3))
    if faces.numel() and int(faces.min()) < 0:
        raise ValueError("faces: expected non-negative vertex indices")
    f = faces.long()
    pairs = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    pairs = torch.sort(pairs, dim=1).values
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    # unique over one int64 key per pair is several times faster than torch.unique(dim=0).
    stride = int(f.max()) + 1 if f.numel() else 1
    keys = torch.unique(pairs[:, 0] * stride + pairs[:, 1])
    return torch.stack([keys // stride, keys % stride], dim=1)


class GraphConv(torch.nn.Module):
    """One Kipf & Welling graph convolution ``Â X W + b`` with ``Â = D^-1/2 (A + I) D^-1/2``.

    The product is ordered so that the aggregation runs over the smaller of the two widths.

    Args:
        in_features: width of the input node features.
        out_features: width of the output node features.
        bias: add a learnable bias.

    Shapes: ``x [N, in]`` or ``[B, N, in]`` (B graphs on the same mesh) → ``[N, out]`` / ``[B, N, out]``.
    """

    def __init__(self, in_features: int, out_features: int, bias: bool = True) -> None:
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        self.weight = torch.nn.Parameter(torch.empty(in_features, out_features))
        self.bias = torch.nn.Parameter(torch.zeros(out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = math.sqrt(6.0 / (self.in_features + self.out_features))
        torch.nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            torch.nn.init.zeros_(self.bias)

    def forward(
        self,
        x: torch.Tensor,
        edges: torch.Tensor,
        edge_weight: torch.Tensor | None = None,
        *,
        check_values: bool = True,
    ) -> torch.Tensor:
        if x.dim() not in (2, 3) or x.shape[-1] != self.in_features:
            raise ValueError(
                f"x: expected shape [N, {self.in_features}] or [B, N, {self.in_features}], got {list(x.shape)}"
            )
        batched = x.dim() == 3
        nodes_first = x.transpose(0, 1) if batched else x  # [N, B, in] or [N, in]

        def aggregate(t: torch.Tensor) -> torch.Tensor:
            return gcn_aggregate(t, edges, edge_weight, check_values=check_values)

        if self.out_features < self.in_features:
            y = aggregate(nodes_first @ self.weight)
        else:
            y = aggregate(nodes_first) @ self.weight
        if self.bias is not None:
            y = y + self.bias
        return y.transpose(0, 1) if batched else y


__all__ = [
    "GraphConv",
    "edges_from_faces",
    "gather_rows",
    "gcn_aggregate",
    "normalised_adjacency",
    "scatter_add_rows",
]
