"""EMAGE's FGD feature extractor ("AESKConv_240_100"): a skeleton-aware convolutional autoencoder.

Dimension legend: B batch, T frames (a multiple of 16 for the encoder, of 32 in EMAGE's protocol),
E skeleton edges (55 for SMPL-X: one per joint, the root's edge runs to a virtual joint), c channels
per edge.

The encoder (EMAGE ``LocalEncoder``, from NeMF) takes rot6d [B, T, 330] (55 joints x 6, root included,
no translation) through 4 skeleton residual blocks. Each block convolves in time (kernel 4, stride 2,
zero padding 1) with a weight masked so that an edge's output channels see only the edges within
distance 2 of it on the kinematic tree, adds a masked 1x1 shortcut, GroupNorm(10) on the residual path,
then mean-pools edges along the tree's chains (55 -> 35 -> 20 -> 20 -> 20) and applies tanh. Channels per
edge grow 6, 6, 6, 12, 12, so features are [B, T/16, 20 x 12 = 240]. The decoder is EMAGE's
``VQDecoderV3`` (two residual blocks, four x2 nearest upsamplings, 240 -> 330). ``fc_mu``/``fc_logvar``
exist (EMAGE's ``VAEConv`` has them) but the evaluator is not variational.

The topology (edges, neighbourhoods, pooling) is computed from the SMPL-X parents exactly as EMAGE's
``models/utils/skeleton.py`` does, in the same orders, so channel layouts match its checkpoint; the
masks and pooling matrices it stores are checked against these on conversion
(``magjax.models.fgd_encoder.emage_fgd_encoder``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse.csgraph import shortest_path

from magjax.body.skeleton import PARENTS
from magjax.core.errors import ModelFileError
from magjax.core.weights import flax_to_torch, torch_to_flax
from magjax.models.configs import FGDConfig


# ------------------------------------------------------------------------------------------ topology
def skeleton_edges(parents: Sequence[int]) -> list[tuple[int, int]]:
    """Edge i ends at joint i; edge 0 runs from the root to a virtual joint ``len(parents)``."""
    j = len(parents)
    return [(0, j)] + [(int(parents[i]), i) for i in range(1, j)]


def edge_neighbours(edges, dist: int) -> list[list[int]]:
    """For every edge, the edges within ``dist`` hops (edges sharing a joint are 1 apart), ascending."""

    n = len(edges)
    adj = np.zeros((n, n))
    for i, a in enumerate(edges):
        for k, b in enumerate(edges):
            if i != k and set(a) & set(b):
                adj[i, k] = 1
    d = shortest_path(adj, unweighted=True, directed=False)
    return [[k for k in range(n) if d[i, k] <= dist] for i in range(n)]


def edge_chains(edges) -> list[list[int]]:
    """The tree split into chains of edge indices at branching joints (degree > 2, the root excepted),
    in EMAGE's depth-first order (children visited in edge order)."""
    degree = np.zeros(max(max(e) for e in edges) + 1, int)
    for a, b in edges:
        degree[a] += 1
        degree[b] += 1
    chains: list[list[int]] = []

    def walk(joint, chain):
        if degree[joint] > 2 and joint != 0:
            chains.append(chain)
            chain = []
        if degree[joint] == 1:
            chains.append(chain)
            return
        for i, (a, b) in enumerate(edges):
            if a == joint:
                walk(b, chain + [i])

    walk(0, [])
    return chains


def pool_groups(edges, last: bool) -> tuple[list[list[int]], list[tuple[int, int]]]:
    """(groups of edges averaged into one, the pooled edges). Chains of odd length keep their first edge
    alone and pair the rest; the last layer pools each whole chain."""
    groups, new_edges = [], []
    for chain in edge_chains(edges):
        if last:
            groups.append(chain)
            continue
        if len(chain) % 2:
            groups.append([chain[0]])
            new_edges.append(edges[chain[0]])
            chain = chain[1:]
        for i in range(0, len(chain), 2):
            groups.append([chain[i], chain[i + 1]])
            new_edges.append((edges[chain[i]][0], edges[chain[i + 1]][1]))
    return groups, new_edges


@dataclasses.dataclass(frozen=True)
class LayerTopology:
    """One encoder layer: edges in, neighbourhoods, pooling groups, channels per edge in and out."""

    edges: tuple
    neighbours: tuple
    groups: tuple
    c_in: int
    c_out: int

    @property
    def pooled(self) -> bool:
        """Whether this layer merges edges (its pooling groups are fewer than its edges)."""
        return len(self.groups) != len(self.edges)

    def conv_mask(self, kernel: int) -> np.ndarray:
        """[kernel, E c_in, E c_out] 0/1: output edge i reads the input channels of its neighbours."""
        e = len(self.edges)
        m = np.zeros((e * self.c_in, e * self.c_out), np.float32)
        for i, nb in enumerate(self.neighbours):
            for k in nb:
                m[k * self.c_in : (k + 1) * self.c_in, i * self.c_out : (i + 1) * self.c_out] = 1
        return np.broadcast_to(m, (kernel,) + m.shape).copy()

    def pool_matrix(self) -> np.ndarray:
        """[E' c_out, E c_out]: row block g averages the edges of group g (EMAGE's SkeletonPool.weight)."""
        c = self.c_out
        w = np.zeros((len(self.groups) * c, len(self.edges) * c), np.float32)
        for g, members in enumerate(self.groups):
            for j in members:
                for ch in range(c):
                    w[g * c + ch, j * c + ch] = 1.0 / len(members)
        return w


def encoder_topology(cfg: FGDConfig, parents: Sequence[int] = PARENTS) -> tuple[LayerTopology, ...]:
    """The four encoder layers' topologies of the kinematic tree ``parents``: edges, neighbourhoods and pooling groups
    per layer, channels growing by ``cfg.grow`` from ``cfg.channel_base``."""
    edges = skeleton_edges(parents)
    if len(edges) * cfg.channel_base != cfg.in_dim:
        raise ValueError(f"{len(parents)} joints x {cfg.channel_base} = {len(edges) * cfg.channel_base} != in_dim {cfg.in_dim}")
    base = [cfg.channel_base]
    for g in cfg.grow:
        base.append(base[-1] * g)
    out = []
    for i in range(cfg.layers):
        groups, new_edges = pool_groups(edges, last=i == cfg.layers - 1)
        out.append(LayerTopology(tuple(edges), tuple(map(tuple, edge_neighbours(edges, cfg.skeleton_dist))),
                                 tuple(map(tuple, groups)), base[i], base[i + 1]))
        edges = new_edges
    if len(out[-1].groups) * base[-1] != cfg.length:
        raise ValueError(f"the encoder ends with {len(out[-1].groups)} edges x {base[-1]} channels != length {cfg.length}")
    return tuple(out)


# ------------------------------------------------------------------------------------------ modules
class SkeletonConv(nn.Module):
    """A Conv1d whose [k, E c_in, E c_out] kernel is multiplied by the topology mask: [B, T, E c_in] ->
    [B, T', E c_out]. ``kernel`` holds EMAGE's ``weight`` (transposed); the mask is a constant."""

    topo: LayerTopology
    kernel_size: int
    stride: int
    padding: int

    @nn.compact
    def __call__(self, x):
        """``x`` [B, T, E c_in] -> [B, T / stride, E c_out]: a conv whose kernel is masked to each edge's neighbourhood.
        """
        e = len(self.topo.edges)
        mask = jnp.asarray(self.topo.conv_mask(self.kernel_size))
        kernel = self.param("kernel", _masked_kaiming(mask), mask.shape)
        bias = self.param("bias", nn.initializers.zeros, (e * self.topo.c_out,))
        y = jax.lax.conv_general_dilated(x, kernel * mask, (self.stride,), [(self.padding, self.padding)],
                                         dimension_numbers=("NWC", "WIO", "NWC"))
        return y + bias


def _masked_kaiming(mask):
    def init(key, shape, dtype=jnp.float32):
        fan_in = jnp.maximum(mask[..., :1].sum(axis=(0, 1)), 1.0)  # per output column: its receptive inputs
        bound = 1.0 / jnp.sqrt(fan_in)
        return jax.random.uniform(key, shape, dtype, -1.0, 1.0) * bound * mask

    return init


class SkeletonResidual(nn.Module):
    """EMAGE SkeletonResidual: tanh(pool(GN(conv_k4_s2(x)) + conv_k1_s2(x))): [B, T, E c_in] -> [B, T/2, E' c_out].

    ``mask`` [B, T] (1 = a real frame; real lengths even) pads a batch of sequences at their ends: padded
    frames are zeroed before the convolutions and left out of GroupNorm's statistics, so each sequence's
    real outputs are those of the sequence alone. Returns (y, mask [B, T/2] or None)."""

    topo: LayerTopology

    @nn.compact
    def __call__(self, x, mask=None):
        """``x`` [B, T, E c_in], ``mask`` [B, T] bool (valid frames) -> ([B, T / 2, E' c_out], the mask at half rate).
        """
        if mask is not None:
            x = x * mask[..., None].astype(x.dtype)
            mask = mask[:, ::2]
        res = SkeletonConv(self.topo, 4, 2, 1, name="residual_0")(x)
        gn_mask = None if mask is None else jnp.broadcast_to(mask[..., None], res.shape).astype(bool)
        res = nn.GroupNorm(num_groups=10, epsilon=1e-5, name="residual_1")(res, mask=gn_mask)
        out = res + SkeletonConv(self.topo, 1, 2, 0, name="shortcut")(x)
        if self.topo.pooled:
            out = out @ jnp.asarray(self.topo.pool_matrix()).T
        return jnp.tanh(out), mask


class LocalEncoder(nn.Module):
    """rot6d [B, T, 330] -> features [B, T/16, 240] (T a multiple of 16). ``mask`` [B, T] marks the real
    frames of a batch padded at the end (real lengths multiples of 16; ``SkeletonResidual``)."""

    cfg: FGDConfig
    parents: tuple = tuple(PARENTS)

    @nn.compact
    def __call__(self, x, mask=None):
        """Poses ``x`` [B, T, 330] (rot6d, 55 joints), ``mask`` [B, T] bool of valid frames -> FGD features [B, T / 16,
        240]."""
        if x.shape[-1] != self.cfg.in_dim:
            raise ValueError(f"FGD encoder input has {x.shape[-1]} channels; it needs {self.cfg.in_dim} (55 joints x rot6d)")
        for i, topo in enumerate(encoder_topology(self.cfg, self.parents)):
            x, mask = SkeletonResidual(topo, name=f"layers_{i}_0")(x, mask)
        return x


def _conv3(features, name):
    return nn.Conv(features, (3,), padding=((1, 1),), name=name)


class _ResBlock(nn.Module):
    channels: int

    @nn.compact
    def __call__(self, x):
        h = jax.nn.leaky_relu(_conv3(self.channels, "model_0")(x), 0.2)
        return x + _conv3(self.channels, "model_2")(h)


class FGDDecoder(nn.Module):
    """EMAGE VQDecoderV3: [B, T/16, 240] -> [B, T, 330]."""

    cfg: FGDConfig

    @nn.compact
    def __call__(self, z):
        """Latents ``z`` [B, T / 16, 240] -> poses [B, T, 330]."""
        cfg = self.cfg
        z = _ResBlock(cfg.length, name="main_0")(z)
        z = _ResBlock(cfg.length, name="main_1")(z)
        idx = 2
        for i in range(cfg.layers):
            z = jnp.repeat(z, 2, axis=1)
            out = cfg.length if i < cfg.layers - 1 else cfg.in_dim
            z = jax.nn.leaky_relu(_conv3(out, f"main_{idx + 1}")(z), 0.2)
            idx += 3
        return _conv3(cfg.in_dim, f"main_{idx}")(z)


class FGDAutoencoder(nn.Module):
    """EMAGE VAESKConv (not variational): ``encode`` [B, T, 330] -> [B, T/16, 240]; ``__call__`` reconstructs."""

    cfg: FGDConfig = FGDConfig()
    parents: tuple = tuple(PARENTS)

    def setup(self):
        """Submodules under EMAGE's names: ``encoder``, ``decoder``, and the checkpoint's unused ``fc_mu`` /
        ``fc_logvar``."""
        self.encoder = LocalEncoder(self.cfg, self.parents)
        self.decoder = FGDDecoder(self.cfg)
        self.fc_mu = nn.Dense(self.cfg.length)  # present in EMAGE's checkpoint; unused (variational=False)
        self.fc_logvar = nn.Dense(self.cfg.length)

    def encode(self, x, mask=None):
        """[B, T, 330] -> [B, T/16, 240] (``mask`` [B, T]: see ``LocalEncoder``)."""
        return self.encoder(x, mask)

    def __call__(self, x):
        """The reconstruction of poses ``x`` [B, T, 330] -> [B, T, 330]."""
        z = self.encoder(x)
        if self.is_initializing():  # create fc_mu / fc_logvar so the tree matches EMAGE's state_dict
            self.fc_mu(z), self.fc_logvar(z)
        return self.decoder(z)


# ---------------------------------------------------------------------------------------------------
# EMAGE's VAESKConv state_dicts

def emage_fgd_state(state_dict: Mapping, parents=None) -> tuple[dict, FGDConfig]:
    """An EMAGE ``VAESKConv`` state_dict (``AESKConv_240_100.bin``; ``module.`` stripped) -> (Flax params of
    ``FGDAutoencoder``, its config). The stored SkeletonConv masks and pooling matrices must equal the ones
    magjax derives from ``parents`` (the SMPL-X kinematic tree; EMAGE reads ``kintree_table[0]`` of
    ``SMPLX_NEUTRAL_2020.npz``); a mismatch names the first differing key."""

    parents = tuple(int(p) for p in (PARENTS if parents is None else parents))
    sd = {(k[len("module."):] if k.startswith("module.") else k): (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v))
          for k, v in state_dict.items()}
    if "encoder.layers.0.0.residual.0.weight" not in sd:
        raise ModelFileError("not an EMAGE FGD evaluator (VAESKConv) state_dict: no 'encoder.layers.0.0.residual.0.weight'")
    cfg = _fgd_config(sd, len(parents))
    try:
        topology = encoder_topology(cfg, parents)
    except ValueError as exc:
        raise ModelFileError(f"the checkpoint does not fit this kinematic tree: {exc}") from None
    for i, topo in enumerate(topology):
        for name, k in (("residual.0", 4), ("shortcut", 1)):
            key = f"encoder.layers.{i}.0.{name}.mask"
            if key in sd and not np.array_equal(sd.pop(key), topo.conv_mask(k).transpose(2, 1, 0)):
                raise ModelFileError(f"{key} differs from the mask of this kinematic tree; pass the parents of the SMPL-X model EMAGE used")
        key = f"encoder.layers.{i}.0.common.0.weight"
        if topo.pooled and (key not in sd or not np.allclose(sd.pop(key), topo.pool_matrix())):
            raise ModelFileError(f"{key} missing or differs from the skeleton pooling of this kinematic tree")
    model = FGDAutoencoder(cfg, parents)
    expected = jax.eval_shape(model.init, jax.random.key(0), np.zeros((1, cfg.window, cfg.in_dim), np.float32))["params"]
    return torch_to_flax(sd, expected=expected, strip_prefix=""), cfg


def _fgd_config(sd, n_joints: int):
    """FGDConfig read off the tensor shapes of a VAESKConv state_dict."""

    layers = len({k.split(".")[2] for k in sd if k.startswith("encoder.layers.")})
    length = int(np.shape(sd["fc_mu.weight"])[0])
    in_dim = int(np.shape(sd["encoder.layers.0.0.residual.0.weight"])[1])
    grow = []
    for i in range(layers):
        c_out, c_in = np.shape(sd[f"encoder.layers.{i}.0.residual.0.weight"])[:2]
        grow.append(int(round(c_out / c_in)))
    return FGDConfig(in_dim=in_dim, length=length, layers=layers, grow=tuple(grow), channel_base=in_dim // n_joints)


def emage_fgd_state_dict(params, parents=None) -> dict[str, np.ndarray]:
    """Flax ``FGDAutoencoder`` params -> an EMAGE VAESKConv state_dict with its SkeletonConv masks and
    pooling matrices (what EMAGE's ``load_state_dict(strict=True)`` expects)."""

    parents = tuple(int(p) for p in (PARENTS if parents is None else parents))
    sd = flax_to_torch(params)
    for i, topo in enumerate(encoder_topology(_fgd_config(sd, len(parents)), parents)):
        sd[f"encoder.layers.{i}.0.residual.0.mask"] = np.ascontiguousarray(topo.conv_mask(4).transpose(2, 1, 0), np.float32)
        sd[f"encoder.layers.{i}.0.shortcut.mask"] = np.ascontiguousarray(topo.conv_mask(1).transpose(2, 1, 0), np.float32)
        if topo.pooled:
            sd[f"encoder.layers.{i}.0.common.0.weight"] = np.asarray(topo.pool_matrix(), np.float32)
    return sd


def emage_fgd_encoder(state_dict: Mapping, parents=None):
    """EMAGE's FGD evaluator as a callable: ``f(rot6d [B, T, 330]) -> features [B, T/16, 240]`` (jitted;
    T a multiple of 16; EMAGE feeds whole test sequences cut to a multiple of 32)."""

    params, cfg = emage_fgd_state(state_dict, parents)
    model = FGDAutoencoder(cfg, tuple(int(p) for p in parents) if parents is not None else FGDAutoencoder.parents)
    apply = jax.jit(lambda p, x: model.apply({"params": p}, x, method=FGDAutoencoder.encode))
    f = lambda rot6d: apply(params, rot6d)
    f.params, f.config = params, cfg
    return f
