import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rdt_jax import crops


def test_crop_of_whole_image_at_same_size_is_identity():
    img = jnp.asarray(np.random.RandomState(0).rand(16, 16, 3) * 255, jnp.float32)
    out = crops.crop(img, jnp.array([8.0, 8.0, 16.0, 16.0]), 16, jnp.zeros(3))
    np.testing.assert_allclose(np.asarray(out), np.asarray(img), atol=1e-3)


def test_crop_outside_uses_fill_and_shape():
    img = jnp.ones((10, 20, 3)) * 100
    fill = jnp.array([1.0, 2.0, 3.0])
    out = crops.crop(img, jnp.array([-50.0, -50.0, 10.0, 10.0]), 7, fill)
    assert out.shape == (7, 7, 3)
    np.testing.assert_allclose(np.asarray(out), np.broadcast_to(fill, (7, 7, 3)))


def test_crop_half_inside_and_aspect():
    img = jnp.zeros((10, 10, 3)).at[:, 5:].set(200.0)
    # window 20 wide x 10 high centred at (5, 5): left half is off-frame columns -5..5
    out = crops.crop(img, jnp.array([5.0, 5.0, 20.0, 10.0]), 20, jnp.full(3, 7.0))
    assert out.shape == (20, 20, 3)
    assert float(out[10, 0, 0]) == 7.0         # outside: fill
    assert float(out[10, 19, 0]) == 7.0        # right of the frame: fill
    assert float(out[10, 12, 0]) == 200.0      # frame column 7


def test_crop_shift_direction():
    img = jnp.zeros((21, 21, 3)).at[10, 15].set(255.0)
    out = crops.crop(img, jnp.array([15.5, 10.5, 5.0, 5.0]), 5, jnp.zeros(3))
    assert np.unravel_index(np.argmax(np.asarray(out[..., 0])), (5, 5)) == (2, 2)


def test_mean_colour():
    img = jnp.stack([jnp.full((4, 4), 1.0), jnp.full((4, 4), 2.0), jnp.full((4, 4), 3.0)], -1)
    np.testing.assert_allclose(np.asarray(crops.mean_colour(img)), [1, 2, 3])
    # uint8, channels not mixed up, a non-square frame: the per-channel mean as float32
    rs = np.random.RandomState(0)
    u8 = rs.randint(0, 256, (37, 53, 3)).astype(np.uint8)
    u8[..., 2] = 255
    m = crops.mean_colour(jnp.asarray(u8))
    assert m.dtype == jnp.float32 and m.shape == (3,)
    np.testing.assert_allclose(np.asarray(m), u8.reshape(-1, 3).astype(np.float64).mean(0), rtol=1e-6)
    assert abs(float(m[2]) - 255.0) < 1e-3


@pytest.mark.exact
def test_crop_of_uint8_frame_equals_crop_of_its_float_copy():
    rs = np.random.RandomState(1)
    u8 = rs.randint(0, 256, (40, 60, 3)).astype(np.uint8)
    win = jnp.array([5.3, 37.2, 30.0, 21.0])          # hangs off the left edge: padding too
    fill = jnp.array([10.0, 20.0, 30.0])
    a = crops.crop(jnp.asarray(u8), win, 17, fill)
    b = crops.crop(jnp.asarray(u8, jnp.float32), win, 17, fill)
    assert a.dtype == jnp.float32 and a.shape == (17, 17, 3)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_window_inside_by_hand():
    hw = (100, 200)                                     # (H, W)
    w = jnp.array([[100.0, 50.0, 20.0, 10.0],          # well inside
                   [11.4, 50.0, 20.0, 10.0],           # left edge at 1.4 px: out (margin 1.5)
                   [11.5, 50.0, 20.0, 10.0],           # left edge at 1.5 px: in
                   [188.5, 50.0, 20.0, 10.0],          # right edge at 198.5 = W - 1.5: in
                   [188.6, 50.0, 20.0, 10.0],          # right edge past it: out
                   [100.0, 94.0, 20.0, 10.0],          # bottom edge at 99 > H - 1.5: out
                   [100.0, 50.0, -20.0, 10.0],         # a negative size counts by its extent
                   [np.nan, 50.0, 20.0, 10.0]])        # never inside
    got = np.asarray(crops.window_inside(w, hw))
    np.testing.assert_array_equal(got, [True, False, True, True, False, False, True, False])
    assert crops.window_inside(w, hw).shape == (8,)


@pytest.mark.exact
def test_padding_colour_is_the_mean_only_where_a_crop_reads_it():
    rs = np.random.RandomState(2)
    u8 = jnp.asarray(rs.randint(0, 256, (48, 64, 3)).astype(np.uint8))
    mean = crops.mean_colour(u8)
    inside = jnp.array([[32.0, 24.0, 20.0, 16.0]])
    outside = jnp.array([[32.0, 24.0, 20.0, 16.0], [3.0, 24.0, 20.0, 16.0]])
    np.testing.assert_array_equal(np.asarray(crops.padding_colour(u8, inside)), 0.0)
    np.testing.assert_array_equal(np.asarray(crops.padding_colour(u8, outside)), np.asarray(mean))
    np.testing.assert_array_equal(np.asarray(crops.padding_colour(u8, None)), np.asarray(mean))
    assert crops.padding_colour(u8, inside).dtype == jnp.float32
    # whatever the window, its crop with padding_colour's fill is its crop with the mean, bit
    # for bit: random sizes, one edge of the window within 3 px of the same edge of the frame
    # (where a bound half a pixel too loose reads the padding), the other coordinate anywhere
    fill_of = jax.jit(crops.padding_colour)
    crop = jax.jit(crops.crop, static_argnums=2)
    for _ in range(300):
        w, h = rs.uniform(2, 40, 2)
        cx, cy = rs.uniform(0, 64), rs.uniform(0, 48)
        side, e = rs.randint(4), rs.uniform(-1.0, 3.0)     # edge's distance into the frame
        cx = [e + w / 2, 64 - e - w / 2, cx, cx][side]
        cy = [cy, cy, e + h / 2, 48 - e - h / 2][side]
        win = jnp.asarray([cx, cy, w, h], jnp.float32)
        n = int(rs.choice([5, 16, 31, 127]))
        np.testing.assert_array_equal(np.asarray(crop(u8, win, n, fill_of(u8, win[None]))),
                                      np.asarray(crop(u8, win, n, mean)))
