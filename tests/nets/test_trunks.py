"""MLP init, Nature CNN layouts, and make_encoder's choice per observation space."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.nets import MLP, NatureCNN, make_encoder
from rlplaybook.nets.encoders import Flatten, OneHot


def test_mlp_orthogonal_init_gains_and_shapes():
    torch.manual_seed(0)
    net = MLP(8, (32, 16), 4, output_gain=0.01)
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(lin.in_features, lin.out_features) for lin in linears] == [(8, 32), (32, 16), (16, 4)]
    first, second, out = (lin.weight.detach() for lin in linears)
    # orthogonal with gain g: the smaller Gram matrix is g^2 I
    torch.testing.assert_close(first.T @ first, 2.0 * torch.eye(8), atol=1e-5, rtol=0)
    torch.testing.assert_close(second @ second.T, 2.0 * torch.eye(16), atol=1e-5, rtol=0)
    torch.testing.assert_close(out @ out.T, 1e-4 * torch.eye(4), atol=1e-7, rtol=0)
    assert all((lin.bias == 0).all() for lin in linears)
    assert net(torch.randn(5, 8)).shape == (5, 4) and net.out_dim == 4


def test_mlp_trunk_layer_norm_and_activation_choice():
    trunk = MLP(3, (10,), None, activation="relu", layer_norm=True)
    assert trunk.out_dim == 10
    assert any(isinstance(m, torch.nn.LayerNorm) for m in trunk)
    y = trunk(torch.randn(64, 3))
    assert (y >= 0).all()  # relu after the norm
    with pytest.raises(ConfigError, match="'tanhh'.*did you mean 'tanh'"):
        MLP(3, (4,), 1, activation="tanhh")


def test_mlp_functional_forward_matches_sequential_modules():
    net = MLP(6, (12, 12), 3, layer_norm=True)
    x = torch.randn(7, 6)
    expected = x
    for module in net:  # the registered modules, applied the ordinary way
        expected = module(expected)
    torch.testing.assert_close(net(x), expected)
    assert len(list(net.parameters())) == 3 * 2 + 2 * 2  # linears + layer norms, once each


@pytest.mark.parametrize("shape", [(4, 84, 84), (84, 84, 4)])
def test_nature_cnn_reads_both_layouts_and_scales_pixels(shape):
    torch.manual_seed(0)
    cnn = NatureCNN(shape)
    frames = torch.randint(0, 256, (2, *shape), dtype=torch.uint8)
    out = cnn(frames)
    assert out.shape == (2, 512) and (out >= 0).all()
    # the same pixels as floats already scaled to [0, 1] give the same features
    x = frames.float() / 255.0
    if cnn.channels_last:
        x = x.permute(0, 3, 1, 2)
    torch.testing.assert_close(out, cnn.linear(cnn.convs(x)))


def test_nature_cnn_channel_orders_agree_given_same_weights():
    torch.manual_seed(0)
    chw, hwc = NatureCNN((3, 40, 40)), NatureCNN((40, 40, 3))
    hwc.load_state_dict(chw.state_dict())
    frames = torch.randint(0, 256, (2, 3, 40, 40), dtype=torch.uint8)
    torch.testing.assert_close(chw(frames), hwc(frames.permute(0, 2, 3, 1)))


def test_small_images_get_small_convolutions():
    cnn = NatureCNN((7, 7, 3))  # MiniGrid view: 8x8/4 convs would not fit
    assert cnn(torch.zeros(1, 7, 7, 3, dtype=torch.uint8)).shape == (1, 512)


def test_make_encoder_per_space():
    box = make_encoder(spaces.Box(-1, 1, (5,)), (16,))
    assert box.features is None and box.out_dim == 16
    assert box(torch.randn(3, 5)).shape == (3, 16)

    multi_dim_box = make_encoder(spaces.Box(-1, 1, (2, 3)), (8,))
    assert isinstance(multi_dim_box.features, Flatten)
    assert multi_dim_box(torch.randn(4, 2, 3)).shape == (4, 8)

    image = make_encoder(spaces.Box(0, 255, (4, 84, 84), np.uint8), (64, 64))
    assert isinstance(image.trunk, NatureCNN) and image.out_dim == 512

    assert make_encoder(spaces.Box(0, 255, (84, 84), np.uint8), (8,)).out_dim == 8  # 2-D: flat


def test_one_hot_features_for_discrete_and_multidiscrete():
    discrete = OneHot(spaces.Discrete(4, start=2))
    torch.testing.assert_close(discrete(torch.tensor([2, 5])), torch.eye(4)[[0, 3]])
    multi = OneHot(spaces.MultiDiscrete([2, 3]))
    out = multi(torch.tensor([[1, 0], [0, 2]]))
    torch.testing.assert_close(out, torch.tensor([[0, 1, 1, 0, 0], [1, 0, 0, 0, 1.0]]))
    enc = make_encoder(spaces.Discrete(6), (8,))
    assert enc(torch.tensor([0, 5, 3])).shape == (3, 8)


def test_dict_encoder_concatenates_one_featurizer_per_key():
    space = spaces.Dict({
        "pos": spaces.Discrete(3),
        "vec": spaces.Box(-1, 1, (2,)),
        "view": spaces.Box(0, 255, (7, 7, 3), np.uint8),
    })
    enc = make_encoder(space, (32,))
    assert enc.features.out_dim == 3 + 2 + 512
    obs = {"pos": torch.tensor([0, 2]), "vec": torch.zeros(2, 2),
           "view": torch.zeros(2, 7, 7, 3, dtype=torch.uint8)}
    assert enc(obs).shape == (2, 32)
    # changing one key's input changes the features: every key is wired in
    before = enc.features(obs)
    after = enc.features({**obs, "pos": torch.tensor([1, 2])})
    assert not torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])


@pytest.mark.parametrize(
    "space",
    [
        spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3))),
        spaces.Text(5),
        spaces.Dict({"inner": spaces.Dict({"x": spaces.Discrete(2)})}),
    ],
)
def test_unsupported_observation_spaces_raise_env_error_naming_them(space):
    with pytest.raises(EnvError) as info:
        make_encoder(space)
    msg = str(info.value)
    assert "not supported" in msg and "supported: Box" in msg
    if isinstance(space, spaces.Dict):
        assert "Dict key 'inner'" in msg  # names the offending key
    else:
        assert str(space) in msg
