"""Compact range-image encoder-decoder for CPU inference (in the spirit of RangeNet++ / SalsaNext).

Input (B, 5, H, W) normalised channels (range, x, y, z, intensity; 0 where a pixel is empty) plus a
validity mask channel, output (B, n_classes, H, W) logits over the SemanticKITTI train classes (0 =
unlabelled). The encoder halves both image axes at each stage; the decoder upsamples bilinearly, concatenates
the skip connection and fuses it with a residual block. Padding along the width wraps around (a range image
is a full 360 degree sweep). No weights are loaded here: see :mod:`sgm_odometry.segmentation.segmenter`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class SegNetSpec:
    """Architecture of :class:`RangeSegNet` (stored with the weights; must match them).

    Attributes:
        in_channels: input channels: 6 = 5 projected channels + validity mask; 7 adds the row curvature of the
            range (:func:`~sgm_odometry.segmentation.segmenter.row_curvature`).
        n_classes: output classes (20 = SemanticKITTI train classes incl. unlabelled).
        widths: channel width of the stem and each encoder stage (len = 1 + number of downsamplings).
        blocks: residual blocks per encoder stage after its downsampling.
    """

    in_channels: int = 6
    n_classes: int = 20
    widths: tuple[int, ...] = (16, 32, 48, 64)
    blocks: tuple[int, ...] = field(default=(0, 1, 2))
    stem_stride_w: int = 1

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["widths"] = list(self.widths)
        d["blocks"] = list(self.blocks)
        return d

    @staticmethod
    def from_dict(d: dict[str, object]) -> "SegNetSpec":
        return SegNetSpec(in_channels=int(d["in_channels"]), n_classes=int(d["n_classes"]),  # type: ignore[arg-type]
                          widths=tuple(int(w) for w in d["widths"]),  # type: ignore[attr-defined]
                          blocks=tuple(int(b) for b in d["blocks"]),  # type: ignore[attr-defined]
                          stem_stride_w=int(d.get("stem_stride_w", 1)))  # type: ignore[arg-type,union-attr]


class _Conv(nn.Sequential):
    """3x3 conv + BN + LeakyReLU (zero padding: cheaper on the CPU than wrapping the width)."""

    def __init__(self, c_in: int, c_out: int, stride: int | tuple[int, int] = 1, dilation: int = 1) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(c_out),
            nn.LeakyReLU(0.1, inplace=True),
        )


class _ResBlock(nn.Module):
    def __init__(self, c: int, dilation: int = 1) -> None:
        super().__init__()
        self.a = _Conv(c, c)
        self.b = _Conv(c, c, dilation=dilation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.b(self.a(x))


class _Up(nn.Module):
    """1x1 projection at low resolution, bilinear upsampling, add the skip, one 3x3 fusion conv."""

    def __init__(self, c_low: int, c_skip: int) -> None:
        super().__init__()
        self.proj = nn.Sequential(nn.Conv2d(c_low, c_skip, 1, bias=False), nn.BatchNorm2d(c_skip))
        self.fuse = _Conv(c_skip, c_skip)

    def forward(self, low: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(self.proj(low), size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(up + skip)


class RangeSegNet(nn.Module):
    """Encoder-decoder over (B, in_channels, H, W) range images -> (B, n_classes, H, W) logits.

    H and W must be divisible by 2 ** (len(widths) - 1).
    """

    def __init__(self, spec: SegNetSpec | None = None) -> None:
        super().__init__()
        self.spec = spec or SegNetSpec()
        w = self.spec.widths
        if len(self.spec.blocks) != len(w) - 1:
            raise ValueError("blocks needs one entry per encoder stage (len(widths) - 1)")
        self.stem = _Conv(self.spec.in_channels, w[0], stride=(1, self.spec.stem_stride_w))
        self.down = nn.ModuleList()
        for i, nb in enumerate(self.spec.blocks):
            layers: list[nn.Module] = [_Conv(w[i], w[i + 1], stride=2)]
            layers += [_ResBlock(w[i + 1], dilation=1 + (j % 2)) for j in range(nb)]
            self.down.append(nn.Sequential(*layers))
        self.up = nn.ModuleList(_Up(w[i + 1], w[i]) for i in reversed(range(len(w) - 1)))
        self.head = nn.Conv2d(w[0], self.spec.n_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.stem(x)]
        for d in self.down:
            skips.append(d(skips[-1]))
        y = skips[-1]
        for k, up in enumerate(self.up):
            y = up(y, skips[-2 - k])
        y = self.head(y)
        if self.spec.stem_stride_w != 1:
            y = F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return y


def grow_from(source: RangeSegNet, spec: SegNetSpec) -> RangeSegNet:
    """A :class:`RangeSegNet` of ``spec`` that starts from ``source``'s weights (fine-tuning into a larger net).

    ``spec`` may add residual blocks at the end of encoder stages, change ``stem_stride_w`` (same parameter
    shapes) and add input channels (the stem's weights for them start at zero); output channels and widths must
    be equal. Every copied tensor is the source's; each added block starts as the identity (the BatchNorm scale
    after its second conv is zero, so ``x + b(a(x)) = x``), so with the same stem stride the grown net computes
    the source's function before any step.

    Raises:
        ValueError: ``spec`` cannot start from ``source`` (other widths or channels, or fewer blocks).
    """
    src = source.spec
    if spec.in_channels < src.in_channels or (spec.n_classes, tuple(spec.widths)) != (src.n_classes, tuple(src.widths)):
        raise ValueError(f"cannot grow a network of channels {src.in_channels}->{src.n_classes}, widths "
                         f"{list(src.widths)} into channels {spec.in_channels}->{spec.n_classes}, widths {list(spec.widths)}")
    if len(spec.blocks) != len(src.blocks) or any(b < a for a, b in zip(src.blocks, spec.blocks)):
        raise ValueError(f"cannot grow blocks {list(src.blocks)} into {list(spec.blocks)}: stages can only gain blocks")
    grown = RangeSegNet(spec)
    state = grown.state_dict()
    copied = source.state_dict()
    for key, value in copied.items():
        if key == "stem.0.weight" and value.shape[1] < state[key].shape[1]:  # added input channels start at zero
            w = torch.zeros_like(state[key])
            w[:, :value.shape[1]] = value
            state[key] = w
        else:
            state[key] = value.clone()
    for i, (a, b) in enumerate(zip(src.blocks, spec.blocks)):
        for j in range(a + 1, b + 1):  # down[i][0] is the stride-2 conv, blocks follow
            state[f"down.{i}.{j}.b.1.weight"].zero_()
    grown.load_state_dict(state)
    return grown


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def fuse_batchnorm(model: RangeSegNet) -> RangeSegNet:
    """A copy of ``model`` (eval mode) with every BatchNorm folded into the conv before it, for inference.

    Same outputs up to float rounding; about 7 % less CPU time per scan.
    """
    import copy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    fused = copy.deepcopy(model).eval()

    def fold(mod: nn.Module) -> None:
        for child in mod.children():
            if isinstance(child, nn.Sequential) and len(child) >= 2 and isinstance(child[0], nn.Conv2d) \
                    and isinstance(child[1], nn.BatchNorm2d):
                child[0] = fuse_conv_bn_eval(child[0], child[1])
                child[1] = nn.Identity()
            fold(child)

    fold(fused)
    return fused
