"""The DeepTracking architectures of the paper's comparison, selectable by name.

Every model maps one input frame ``x_t`` (B, 2, rows, cols), channels ``[visibility, occupancy]``
as :data:`trackcmp.sequence.CHANNELS` (a blanked frame is all zeros), and its state ``h_{t-1}`` (a
list of (B, C_l, rows, cols) tensors, all zero at the start) to the occupancy *logits*
(B, 1, rows, cols) of the unoccluded world ``y_t`` and the new state.  ``sigmoid(logits)`` is
P(y_t | x_1:t).  All convolutions use "same" padding, so maps keep the grid's size.

Architectures (parameter counts at 101 x 101, from :func:`count_parameters`; "static" is the
per-pixel bias maps):

=====================  =======================================================  ==========  ==========
name                   design                                                   parameters  of which
                                                                                            static
=====================  =======================================================  ==========  ==========
rnn16                  AAAI 2016: 7x7 sigmoid encoder 2->16, 7x7 sigmoid             27,473           0
                       hidden conv [enc, h]->16, 7x7 decoder 16->1
rnn48                  the same with 48 hidden maps                                 154,513           0
gru3_16_a              3 ConvGRU x 16, dense kernels 3x3, 5x5, 9x9 (receptive       170,753           0
                       fields 3, 7, 15 as the dilated stack), 1x1 decoder of
                       the last layer
gru3dilconv_16         3 ConvGRU x 16, 3x3 kernels dilated 1, 2, 4 (receptive        35,585           0
                       fields 3, 7, 15), 1x1 decoder of the last layer
gru3dilconv_48         the same, 1x1 decoder of all 48 maps                          35,617           0
gru3dilconvbias_16     gru3dilconv_16 + a learned per-pixel bias map on the       1,514,730   1,479,145
                       output of every convolution (static memory)
gru3dilconvbias_48     gru3dilconv_48 + the same static memory                    1,514,762   1,479,145
gru3dilconvfb_48       gru3dilconv_48 whose first layer also reads the top          42,529           0
                       layer's previous state (feedback; not in the paper)
=====================  =======================================================  ==========  ==========

Differences from the paper (1,506,865 parameters for the full model, 489,648 = 101 x 101 x 48 of
them static):

* Static memory.  The paper adds per-pixel biases "to the output of every convolutional
  operation" but counts one 101 x 101 map per hidden feature map (48).  A ConvGRU layer of C maps
  has three convolution outputs per map (update gate, reset gate, candidate), and the decoder
  one more, so biasing every convolution's output, as the text says, takes
  101 x 101 x (3 x 48 + 1) = 1,479,145 values.  We follow the text; the paper's count matches a
  single bias map per hidden map.
* Dynamic part.  With 3x3 kernels on three layers of 16 maps a ConvGRU stack has ~35.5k
  weights; the paper's 1,506,865 - 489,648 = 1,017,217 non-static parameters cannot come from
  that design (it would need e.g. much wider layers or larger kernels, which the text does not
  describe), so we do not try to match it.  (Our full model's total, 1,514,762, is close to the
  paper's only because our static memory is three times larger.)  The dense variant ``gru3_16_a`` uses the
  smallest dense kernels (3, 5, 9) that give each layer the dilated layer's receptive field;
  it has ~4.8x the dilated model's parameters, not the "one third more" the paper reports, for
  which the paper gives no kernel sizes.
* Decoder.  "A simple convolution": we use 1x1 (the 15 x 15 receptive field is then the
  hidden stack's, as the paper states), with a bias map in the ``bias`` variants.
* ``rnn*`` with 32 hidden maps is exactly the public DeepTracking v1.1 network (78,449
  parameters), which the tests check.

Feedback (``gru3dilconvfb_48``, our addition).  With a blank input a stacked ConvGRU can carry
what it has seen only in each layer's own recurrence, and a 3x3 kernel dilated by d moves a state
only along the lattice of d cells: by 0 or d cells a frame, or 2d through the reset gate (the gate
convolution, then the candidate's on ``r h``).  The three layers thus carry 0-2 cells a frame (layer
1), 0, 2 or 4 (layer 2) and 0, 4 or 8 (layer 3), at 0.2 m and 8 Hz up to 3.2, 6.4 and 12.8 m/s; a
cyclist at 3 cells a frame (4.8 m/s) or a car at 6-7 (10-11 m/s) lies between lattice points and
can be moved only by blurring (tests/test_deeptracking_models.py measures these reaches).  Feeding
the top layer's previous state h3_{t-1} into the first layer beside x_t closes the loop through the
whole stack: each frame the state passes the 1-, 2- and 4-dilated kernels in turn, and reaches every
cell within 14 of where it was.  The feedback's weights are new input channels of layer 1;
:func:`grow_state_dict` starts them at zero from a trained ``gru3dilconv_48``, so that a fine-tune
begins from that model's function exactly.

Gate order in the fused gate convolution: output channels ``[:C]`` are the update gate z,
``[C:]`` the reset gate r (see :mod:`deeptracking.convgru`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .convgru import ConvGRUCell, same_padding

INPUT_CHANNELS = 2  # [visibility, occupancy]


@dataclass(frozen=True)
class ArchitectureSpec:
    """What a named architecture is made of.

    kind: "rnn" (the AAAI 2016 network) or "gru" (a ConvGRU stack).
    hidden: feature maps per recurrent layer.
    kernels, dilations: per recurrent layer (odd kernel edges in cells; dilation in cells).
    decode: "last" (decode the last layer's maps) or "all" (all layers' maps).
    static_bias: learn a per-pixel bias map on every convolution's output.
    encoder: encoder maps (rnn only).
    feedback: the first layer also reads the last layer's previous state (gru only; see above).
    """

    name: str
    kind: str
    hidden: tuple[int, ...]
    kernels: tuple[int, ...]
    dilations: tuple[int, ...]
    decode: str = "last"
    static_bias: bool = False
    encoder: int = 0
    summary: str = ""
    feedback: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def _gru3(name, kernels, dilations, decode, bias, summary):
    return ArchitectureSpec(name, "gru", (16, 16, 16), kernels, dilations, decode, bias, 0, summary)


_DIL = ((3, 3, 3), (1, 2, 4))
ARCHITECTURES: dict[str, ArchitectureSpec] = {
    s.name: s
    for s in [
        ArchitectureSpec("rnn16", "rnn", (16,), (7,), (1,), "last", False, 16, "AAAI 2016 network, 16 hidden maps"),
        ArchitectureSpec("rnn48", "rnn", (48,), (7,), (1,), "last", False, 16, "AAAI 2016 network, 48 hidden maps"),
        _gru3("gru3_16_a", (3, 5, 9), (1, 1, 1), "last", False, "3 ConvGRU x 16, dense 3/5/9 kernels, decode last"),
        _gru3("gru3dilconv_16", *_DIL, "last", False, "3 ConvGRU x 16, 3x3 dilated 1/2/4, decode last"),
        _gru3("gru3dilconv_48", *_DIL, "all", False, "3 ConvGRU x 16, 3x3 dilated 1/2/4, decode all 48"),
        _gru3("gru3dilconvbias_16", *_DIL, "last", True, "gru3dilconv_16 + per-pixel static biases"),
        _gru3("gru3dilconvbias_48", *_DIL, "all", True, "gru3dilconv_48 + per-pixel static biases"),
        ArchitectureSpec("gru3dilconvfb_48", "gru", (16, 16, 16), *_DIL, "all", False, 0,
                         "gru3dilconv_48 + feedback of the top layer's state into the first", feedback=True),
    ]
}
BASELINE_DT = "gru3dilconv_48"  # the paper's BaselineDT (with --stm: its STM model)


class DeepTrackingRNN(nn.Module):
    """The original DeepTracking network (Ondruska & Posner, AAAI 2016).

    encoder e = sigmoid(conv7x7(x)); state h_t = sigmoid(conv7x7([e, h_{t-1}])); output logits
    conv7x7(h_t).  All 7x7 with padding 3.
    """

    def __init__(self, spec: ArchitectureSpec, grid_shape: tuple[int, int]):
        super().__init__()
        self.spec = spec
        self.grid_shape = tuple(grid_shape)
        (hidden,), (k,) = spec.hidden, spec.kernels
        pad = same_padding(k, 1)
        self.encoder = nn.Conv2d(INPUT_CHANNELS, spec.encoder, k, padding=pad)
        self.hidden = nn.Conv2d(spec.encoder + hidden, hidden, k, padding=pad)
        self.decoder = nn.Conv2d(hidden, 1, k, padding=pad)
        self.state_channels = (hidden,)

    def step(self, x: torch.Tensor, state: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        e = torch.sigmoid(self.encoder(x))
        h = torch.sigmoid(self.hidden(torch.cat([e, state[0]], dim=1)))
        return self.decoder(h), [h]


class DeepTrackingGRU(nn.Module):
    """A stack of ConvGRU layers (layer l reads layer l-1's new state), then a 1x1 decoder."""

    def __init__(self, spec: ArchitectureSpec, grid_shape: tuple[int, int]):
        super().__init__()
        self.spec = spec
        self.grid_shape = tuple(grid_shape)
        bias_shape = self.grid_shape if spec.static_bias else None
        # with feedback the first layer reads [x_t, h_last_{t-1}]
        cells, c_in = [], INPUT_CHANNELS + (spec.hidden[-1] if spec.feedback else 0)
        for c, k, d in zip(spec.hidden, spec.kernels, spec.dilations):
            cells.append(ConvGRUCell(c_in, c, k, d, bias_shape))
            c_in = c
        self.cells = nn.ModuleList(cells)
        self.state_channels = tuple(spec.hidden)
        decoded = sum(spec.hidden) if spec.decode == "all" else spec.hidden[-1]
        self.decoder = nn.Conv2d(decoded, 1, 1)
        self.decoder_map = nn.Parameter(torch.zeros(1, 1, *self.grid_shape)) if spec.static_bias else None

    @property
    def receptive_field(self) -> int:
        """Cells of the input one output cell sees in a single step, along each axis."""
        return 1 + sum(c.receptive_field - 1 for c in self.cells)

    def step(self, x: torch.Tensor, state: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        new = []
        inp = first_layer_input(self, x, state)
        for cell, h in zip(self.cells, state):
            inp = cell(inp, h)
            new.append(inp)
        dec = torch.cat(new, dim=1) if self.spec.decode == "all" else new[-1]
        y = self.decoder(dec)
        if self.decoder_map is not None:
            y = y + self.decoder_map
        return y, new


def first_layer_input(model: nn.Module, x: torch.Tensor, state: list[torch.Tensor]) -> torch.Tensor:
    """What the first ConvGRU layer reads: ``x``, and with feedback the last layer's previous state beside it."""
    if not model.spec.feedback:
        return x
    return torch.cat([x, state[-1].to(x.dtype)], dim=1)


def grown_from(spec: ArchitectureSpec) -> ArchitectureSpec | None:
    """The architecture whose trained weights :func:`grow_state_dict` turns into ``spec``'s, or None."""
    if not spec.feedback:
        return None
    return next((s for s in ARCHITECTURES.values()
                 if not s.feedback and (s.kind, s.hidden, s.kernels, s.dilations, s.decode, s.static_bias)
                 == (spec.kind, spec.hidden, spec.kernels, spec.dilations, spec.decode, spec.static_bias)), None)


def grow_state_dict(weights: dict, into: str) -> dict:
    """The weights of a trained :func:`grown_from` model as weights of architecture ``into``, computing
    the same function: the feedback's new input channels of the first layer start at zero (and get
    gradients at once, since the state they read is not zero), every other weight is copied."""
    spec = get_spec(into)
    if grown_from(spec) is None:
        raise ValueError(f"{into} has no smaller architecture to grow from")
    C = spec.hidden[-1]
    out = dict(weights)
    for conv in ("gates", "candidate"):
        w = weights[f"cells.0.{conv}.weight"]  # (out, INPUT_CHANNELS + hidden[0], k, k): [x, h]
        if w.shape[1] != INPUT_CHANNELS + spec.hidden[0]:
            raise ValueError(f"cells.0.{conv}.weight has {w.shape[1]} input channels; a {grown_from(spec).name} has "
                             f"{INPUT_CHANNELS + spec.hidden[0]}")
        zeros = w.new_zeros(w.shape[0], C, *w.shape[2:])
        out[f"cells.0.{conv}.weight"] = torch.cat([w[:, :INPUT_CHANNELS], zeros, w[:, INPUT_CHANNELS:]], dim=1)
    return out


def get_spec(name: str) -> ArchitectureSpec:
    if not isinstance(name, str) or name not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {name!r}; choose one of {', '.join(ARCHITECTURES)}")
    return ARCHITECTURES[name]


def build_model(name: str, grid_shape: tuple[int, int] = (101, 101)) -> nn.Module:
    """A freshly initialised model of architecture ``name`` for grids of ``grid_shape`` (rows, cols)."""
    spec = get_spec(name)
    rows, cols = (int(v) for v in grid_shape)
    if rows < 1 or cols < 1:
        raise ValueError(f"grid_shape must be positive; got {grid_shape}")
    cls = DeepTrackingRNN if spec.kind == "rnn" else DeepTrackingGRU
    return cls(spec, (rows, cols))


def init_state(model: nn.Module, batch: int, device=None, dtype=torch.float32, memory_format=torch.contiguous_format,
               shape: tuple[int, int] | None = None):
    """The all-zero state h_0 for ``batch`` sequences (of ``shape`` cells; default the model's grid,
    another only for a model without bias maps, e.g. on training crops)."""
    rows, cols = model.grid_shape if shape is None else shape
    return [
        torch.zeros(batch, c, rows, cols, device=device, dtype=dtype).contiguous(memory_format=memory_format)
        for c in model.state_channels
    ]


def count_parameters(model_or_name, grid_shape: tuple[int, int] = (101, 101)) -> tuple[int, int]:
    """(total, static) trainable parameters; static = the per-pixel bias maps."""
    model = build_model(model_or_name, grid_shape) if isinstance(model_or_name, str) else model_or_name
    total = sum(p.numel() for p in model.parameters())
    static = sum(p.numel() for n, p in model.named_parameters() if n.endswith("_map"))
    return total, static


def parameter_table(grid_shape: tuple[int, int] = (101, 101)) -> str:
    """The architecture table of this module's docstring, recomputed."""
    lines = [f"{'name':<20} {'parameters':>11} {'static':>11}  design"]
    for name, spec in ARCHITECTURES.items():
        total, static = count_parameters(name, grid_shape)
        lines.append(f"{name:<20} {total:>11,} {static:>11,}  {spec.summary}")
    return "\n".join(lines)
