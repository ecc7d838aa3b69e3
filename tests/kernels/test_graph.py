"""Mesh-graph ops: Warp kernels and the CSR product against the pure-torch reference, gradients, edge cases,
bad inputs."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.kernels import (
    GraphConv,
    edges_from_faces,
    gather_rows,
    gcn_aggregate,
    normalised_adjacency,
    reference,
    scatter_add_rows,
)


def tol(dtype):
    return dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)


def randn(gen, shape, dtype, device):
    return torch.randn(shape, generator=gen, dtype=torch.float64).to(device, dtype)


def random_edges(gen, num_nodes, num_edges, device, duplicates=True):
    """Random undirected edges without self-loops; with duplicates, some rows repeat (also reversed)."""
    a = torch.randint(0, num_nodes, (num_edges,), generator=gen)
    b = (a + torch.randint(1, num_nodes, (num_edges,), generator=gen)) % num_nodes
    edges = torch.stack([a, b], dim=1)
    if duplicates:
        edges = torch.cat([edges, edges[:3], edges[:2].flip(1)])
    return edges.to(device)


def grads_match(fn_ours, fn_ref, inputs, cotangent, dtype):
    ours = torch.autograd.grad(fn_ours(*inputs), inputs, cotangent)
    ref = torch.autograd.grad(fn_ref(*inputs), inputs, cotangent)
    loose = dict(rtol=1e-4, atol=1e-5) if dtype == torch.float32 else tol(dtype)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b, **loose)


@pytest.mark.parametrize("feature_shape", [(), (1,), (5,), (2, 3)], ids=["scalar", "D1", "D5", "2x3"])
def test_gather_rows(feature_shape, dtype, device, gen):
    x = randn(gen, (9, *feature_shape), dtype, device).requires_grad_()
    index = torch.randint(0, 9, (23,), generator=gen).to(device)  # repeats: a contended scatter backward
    out = gather_rows(x, index)
    torch.testing.assert_close(out, reference.gather_rows(x, index), rtol=0, atol=0)
    v = randn(gen, out.shape, dtype, device)
    grads_match(lambda t: gather_rows(t, index), lambda t: reference.gather_rows(t, index), (x,), v, dtype)


@pytest.mark.parametrize("feature_shape", [(), (4,), (2, 3)], ids=["scalar", "D4", "2x3"])
def test_scatter_add_rows(feature_shape, dtype, device, gen):
    src = randn(gen, (31, *feature_shape), dtype, device).requires_grad_()
    index = torch.randint(0, 7, (31,), generator=gen).to(device)
    out = scatter_add_rows(src, index, 10)  # rows 7..9 receive nothing
    assert out.shape == (10, *feature_shape)
    torch.testing.assert_close(out, reference.scatter_add_rows(src, index, 10), **tol(dtype))
    assert torch.all(out[7:] == 0)
    v = randn(gen, out.shape, dtype, device)
    grads_match(
        lambda t: scatter_add_rows(t, index, 10), lambda t: reference.scatter_add_rows(t, index, 10), (src,), v, dtype
    )


@pytest.fixture(params=["rows", "features", "csr"])
def spmm_layout(request, monkeypatch):
    """Both thread layouts of the Warp spmm and the CSR product on every device (each device uses one of
    them by default; with edge weights "csr" falls back to the device's Warp layout)."""
    from monocloth_warp.kernels import graph

    monkeypatch.setattr(graph, "SPMM_LAYOUT", request.param)
    return request.param


@pytest.mark.parametrize("weighted", [False, True])
def test_gcn_aggregate(weighted, dtype, device, gen, spmm_layout):
    num_nodes = 12
    edges = random_edges(gen, num_nodes - 2, 20, device)  # nodes 10 and 11 stay isolated
    x = randn(gen, (num_nodes, 6), dtype, device).requires_grad_()
    inputs = [x]
    weight = None
    if weighted:
        weight = torch.rand(edges.shape[0], generator=gen, dtype=torch.float64).to(device, dtype).requires_grad_()
        inputs.append(weight)
    out = gcn_aggregate(x, edges, weight)
    ref = reference.gcn_aggregate(x, edges, weight)
    torch.testing.assert_close(out, ref, **tol(dtype))
    torch.testing.assert_close(out[10:], x[10:], rtol=0, atol=0)  # isolated nodes keep their features

    def ours(x, w=None):
        return gcn_aggregate(x, edges, w)

    def theirs(x, w=None):
        return reference.gcn_aggregate(x, edges, w)

    grads_match(ours, theirs, tuple(inputs), randn(gen, out.shape, dtype, device), dtype)


def test_unweighted_coefficients_follow_in_place_changes_of_edges(device, gen, spmm_layout):
    edges = random_edges(gen, 9, 14, device)
    x = randn(gen, (10, 4), torch.float64, device)
    torch.testing.assert_close(gcn_aggregate(x, edges), reference.gcn_aggregate(x, edges), **tol(torch.float64))
    edges[0] = edges[1]  # the coefficients are cached per edges tensor: an in-place change builds them again
    torch.testing.assert_close(gcn_aggregate(x, edges), reference.gcn_aggregate(x, edges), **tol(torch.float64))


def test_gcn_aggregate_equals_dense_normalised_adjacency(device, gen):
    edges = random_edges(gen, 7, 9, device)
    w = torch.rand(edges.shape[0], generator=gen, dtype=torch.float64).to(device)
    adjacency = torch.eye(7, dtype=torch.float64, device=device)
    for (i, j), wij in zip(edges.tolist(), w.tolist(), strict=True):
        adjacency[i, j] += wij
        adjacency[j, i] += wij
    d = adjacency.sum(1).rsqrt()
    x = randn(gen, (7, 3), torch.float64, device)
    torch.testing.assert_close(gcn_aggregate(x, edges, w), (d[:, None] * adjacency * d[None]) @ x)


def dense_normalised_adjacency(edges, num_nodes):
    adjacency = torch.eye(num_nodes, dtype=torch.float64)
    for i, j in edges.tolist():
        adjacency[i, j] += 1.0
        adjacency[j, i] += 1.0
    d = adjacency.sum(1).rsqrt()
    return d[:, None] * adjacency * d[None]


@pytest.mark.parametrize("dtype_", [torch.float32, torch.float64])
def test_normalised_adjacency_is_the_dense_matrix_and_cached(dtype_, device, gen):
    edges = random_edges(gen, 9, 14, device)  # duplicates add up; node 9 stays isolated
    adjacency = normalised_adjacency(edges, 10, dtype_)
    assert adjacency.layout == torch.sparse_csr and adjacency.dtype == dtype_ and adjacency.device == edges.device
    torch.testing.assert_close(adjacency.to_dense().cpu().double(), dense_normalised_adjacency(edges.cpu(), 10),
                               **tol(dtype_))  # fmt: skip
    assert normalised_adjacency(edges, 10, dtype_) is adjacency  # built once per edges tensor
    edges[0] = edges[1]  # an in-place change builds it again
    torch.testing.assert_close(normalised_adjacency(edges, 10, dtype_).to_dense().cpu().double(),
                               dense_normalised_adjacency(edges.cpu(), 10), **tol(dtype_))  # fmt: skip
    empty = normalised_adjacency(torch.zeros((0, 2), dtype=torch.int64, device=device), 3, dtype_)
    torch.testing.assert_close(empty.to_dense(), torch.eye(3, dtype=dtype_, device=device))
    with pytest.raises(ValueError, match="edges: expected no self-loops"):
        normalised_adjacency(torch.tensor([[1, 1]], device=device), 3)
    with pytest.raises(TypeError, match="dtype: expected one of"):
        normalised_adjacency(edges, 10, torch.float16)


def test_csr_product_matches_the_warp_kernel_and_float64(device, gen, monkeypatch):
    """The CSR product (the CPU's default without edge weights) against both Warp layouts and the float64
    reference: values and the gradient of random cotangents."""
    from monocloth_warp.kernels import graph

    edges = random_edges(gen, 40, 90, device)
    x64 = randn(gen, (42, 3, 5), torch.float64, device)
    v64 = randn(gen, (42, 3, 5), torch.float64, device)
    expected = reference.gcn_aggregate(x64, edges)
    (expected_grad,) = torch.autograd.grad(reference.gcn_aggregate(x64.requires_grad_(), edges), x64, v64)
    results = {}
    for layout in ("csr", "rows", "features"):
        monkeypatch.setattr(graph, "SPMM_LAYOUT", layout)
        for dtype in (torch.float32, torch.float64):
            x = x64.detach().to(dtype).requires_grad_()
            out = gcn_aggregate(x, edges)
            (grad,) = torch.autograd.grad(out, x, v64.to(dtype))
            torch.testing.assert_close(out.double(), expected, **tol(dtype))
            torch.testing.assert_close(grad.double(), expected_grad, **tol(dtype))
            results[layout, dtype] = out.detach(), grad
    for layout in ("rows", "features"):
        torch.testing.assert_close(results["csr", torch.float32], results[layout, torch.float32], rtol=1e-6, atol=1e-6)


def test_gcn_aggregate_duplicate_edges_add_up(device):
    edges = torch.tensor([[0, 1], [1, 0], [0, 1]], device=device)
    x = torch.tensor([[1.0], [0.0]], device=device)
    # A[0,1] = 3 → D = diag(4, 4): out = (A + I) x / 4
    torch.testing.assert_close(gcn_aggregate(x, edges), torch.tensor([[0.25], [0.75]], device=device))


def test_gcn_aggregate_empty_edge_list_is_identity(dtype, device, gen):
    x = randn(gen, (5, 3), dtype, device)
    edges = torch.zeros((0, 2), dtype=torch.int64, device=device)
    torch.testing.assert_close(gcn_aggregate(x, edges), x, rtol=0, atol=0)


def test_empty_nodes(device):
    x = torch.zeros((0, 4), device=device, requires_grad=True)
    edges = torch.zeros((0, 2), dtype=torch.int32, device=device)
    assert gcn_aggregate(x, edges).shape == (0, 4)
    index = torch.zeros(0, dtype=torch.int64, device=device)
    out = gather_rows(x, index)
    assert out.shape == (0, 4)
    assert scatter_add_rows(out, index, 3).shape == (3, 4)


def test_gradcheck_float64(device, gen, spmm_layout):
    edges = random_edges(gen, 6, 7, device)
    x = randn(gen, (6, 2), torch.float64, device).requires_grad_()
    w = (torch.rand(edges.shape[0], generator=gen, dtype=torch.float64) + 0.1).to(device).requires_grad_()
    assert torch.autograd.gradcheck(lambda x, w: gcn_aggregate(x, edges, w), (x, w))
    index = torch.randint(0, 6, (9,), generator=gen).to(device)
    assert torch.autograd.gradcheck(lambda x: gather_rows(x, index), (x,))
    assert torch.autograd.gradcheck(lambda x: scatter_add_rows(x, index[:6] % 4, 4), (x,))


def test_repeated_backward_non_contiguous_and_no_grad(device, gen):
    edges = random_edges(gen, 8, 10, device)
    base = randn(gen, (6, 8), torch.float64, device)
    x = base.t().requires_grad_()  # [8, 6], non-contiguous
    out = gcn_aggregate(x, edges)
    torch.testing.assert_close(out, reference.gcn_aggregate(x.detach().contiguous(), edges))
    loss = out.square().sum()
    (g1,) = torch.autograd.grad(loss, x, retain_graph=True)
    (g2,) = torch.autograd.grad(loss, x)
    torch.testing.assert_close(g1, g2, rtol=0, atol=0)
    with torch.no_grad():
        assert not gcn_aggregate(x, edges).requires_grad


def test_edges_from_faces(device, gen):
    faces = torch.randint(0, 15, (30, 3), generator=gen)
    faces[0] = torch.tensor([3, 3, 4])  # degenerate triangle
    faces = faces.to(device)
    edges = edges_from_faces(faces)
    assert edges.dtype == torch.int64 and edges.device.type == device.type
    assert torch.equal(edges.cpu(), reference.edges_from_faces(faces.cpu()))
    assert torch.all(edges[:, 0] < edges[:, 1])
    assert edges_from_faces(torch.zeros((0, 3), dtype=torch.int32, device=device)).shape == (0, 2)


def test_edges_from_faces_on_a_closed_mesh(device):
    tetrahedron = torch.tensor([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]], device=device)
    assert edges_from_faces(tetrahedron).shape == (6, 2)


@pytest.mark.parametrize("widths", [(5, 3), (3, 7)], ids=["narrowing", "widening"])
def test_graph_conv(widths, device, gen):
    torch.manual_seed(0)
    layer = GraphConv(*widths).to(device)
    edges = random_edges(gen, 10, 15, device)
    x = randn(gen, (10, widths[0]), torch.float32, device)
    expected = reference.gcn_aggregate(x, edges) @ layer.weight + layer.bias
    torch.testing.assert_close(layer(x, edges), expected, rtol=1e-5, atol=1e-5)
    batched = torch.stack([x, 2 * x])
    out = layer(batched, edges)
    assert out.shape == (2, 10, widths[1])
    torch.testing.assert_close(out[1], reference.gcn_aggregate(2 * x, edges) @ layer.weight + layer.bias)
    out.sum().backward()
    assert layer.weight.grad is not None and torch.isfinite(layer.weight.grad).all()
    with pytest.raises(ValueError, match=r"x: expected shape \[N, 5\]|x: expected shape \[N, 3\]"):
        layer(x[:, :2], edges)


@pytest.mark.parametrize(
    "call, error, pattern",
    [
        (lambda x, e, i: gather_rows(x, i + 9), ValueError, r"index: expected indices in \[0, 9\)"),
        (lambda x, e, i: gather_rows(x, i.float()), TypeError, r"index: expected dtype int32 or int64"),
        (lambda x, e, i: gather_rows(x, i[None]), ValueError, r"index: expected a 1-D tensor"),
        (lambda x, e, i: gather_rows(x.long(), i), TypeError, r"x: expected dtype float32 or float64"),
        (lambda x, e, i: scatter_add_rows(x, i, 2), ValueError, r"index: expected indices in \[0, 2\)"),
        (lambda x, e, i: scatter_add_rows(x, i[:3], 9), ValueError, r"index: .*M=9"),
        (lambda x, e, i: scatter_add_rows(x, i, -1), ValueError, r"num_nodes: expected a non-negative int"),
        (lambda x, e, i: gcn_aggregate(x, e[:, :1]), ValueError, r"edges: expected shape \[E, 2\]"),
        (lambda x, e, i: gcn_aggregate(x, e + 7), ValueError, r"edges: expected indices in \[0, 9\)"),
        (lambda x, e, i: gcn_aggregate(x, torch.stack([i, i], 1)), ValueError, r"edges: expected no self-loops"),
        (lambda x, e, i: gcn_aggregate(x, e, torch.ones(2)), ValueError, r"edge_weight: .*E=3"),
        (
            lambda x, e, i: gcn_aggregate(x, e, torch.ones(3).double()),
            TypeError,
            r"edge_weight: expected dtype float32",
        ),
        (
            lambda x, e, i: gcn_aggregate(x, e, torch.tensor([1.0, float("nan"), 1.0])),
            ValueError,
            r"edge_weight: .*finite",
        ),
        (
            lambda x, e, i: gcn_aggregate(x, e, torch.tensor([1.0, -1.0, 1.0])),
            ValueError,
            r"edge_weight: .*non-negative",
        ),
        (lambda x, e, i: edges_from_faces(e), ValueError, r"faces: expected shape \[F, 3\]"),
        (lambda x, e, i: edges_from_faces(-torch.ones(2, 3, dtype=torch.int64)), ValueError, r"faces: .*non-negative"),
        (lambda x, e, i: edges_from_faces(torch.ones(2, 3)), TypeError, r"faces: expected dtype int32 or int64"),
    ],
)
def test_bad_inputs(call, error, pattern):
    x = torch.zeros(9, 2)
    edges = torch.tensor([[0, 1], [1, 2], [2, 3]])
    index = torch.tensor([0, 4, 8, 1, 1, 2, 3, 0, 5])
    with pytest.raises(error, match=pattern):
        call(x, edges, index)


def test_mismatched_devices():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device to mismatch with the CPU")
    with pytest.raises(ValueError, match=r"index: expected a tensor on cuda"):
        gather_rows(torch.zeros(3, 2, device="cuda"), torch.zeros(2, dtype=torch.int64))
