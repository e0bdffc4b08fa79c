"""The input-pipeline benchmark reads what lerobot-train reads: a video LeRobotDataset, 8-frame windows."""

import pytest
import torch

from lerobot_cotinyvla.bench.input_pipeline import (
    dataloader,
    model_step_estimate,
    pipeline_config,
    preprocessor_stage_seconds,
    write_video_dataset,
)


@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory):
    return write_video_dataset(tmp_path_factory.mktemp("video") / "ds", episodes=2, frames=24, size=64)


def test_samples_are_two_decoded_eight_frame_windows(video_dataset, tiny_backbone):
    config = pipeline_config(str(tiny_backbone))
    batch = next(iter(dataloader(video_dataset, config, workers=0, batch_size=2)))
    for key in ("observation.images.image", "observation.images.image2"):
        assert batch[key].shape == (2, 8, 3, 64, 64)
        frames = batch[key][0]
        assert not torch.equal(frames[0], frames[-1])  # eight distinct decoded frames, not one repeated


def test_the_preprocessor_is_timed_step_by_step_on_a_real_batch(video_dataset, tiny_backbone):
    config = pipeline_config(str(tiny_backbone))
    batch = next(iter(dataloader(video_dataset, config, workers=0, batch_size=2)))
    stages = list(preprocessor_stage_seconds(config, batch, repeats=1))
    # Resizing and patching run after the move to the device, so that on a GPU they run there.
    pixel_work = ["NormalizerProcessorStep", "DeviceProcessorStep", "ResizeFramesStep", "VisionPatchesStep"]
    assert stages[-4:] == pixel_work


def test_the_model_step_estimate_counts_the_full_size_model(tiny_backbone):
    estimate = model_step_estimate(pipeline_config(str(tiny_backbone)), batch_size=8)
    assert 0.09e9 < estimate["vision_parameters"] < 0.11e9
    assert estimate["patches_per_sample"] == 16 * 196 and estimate["tokens_per_sample"] > 16 * 49
    assert 0.05 < estimate["step_s"] < 0.5


@pytest.mark.parametrize("size", [64, 224])
def test_vision_patches_equal_the_transformers_image_processor(tiny_backbone, size):
    from transformers.models.qwen2_vl import Qwen2VLImageProcessor

    from lerobot_cotinyvla.policy.backbone import load_processor
    from lerobot_cotinyvla.policy.processor_cotinyvla import qwen_vision_patches

    processor = Qwen2VLImageProcessor.from_dict(load_processor(tiny_backbone).image_processor.to_dict())
    images = torch.rand(6, 3, size, size, generator=torch.Generator().manual_seed(size))
    expected = processor(images=list(images), do_resize=False, do_rescale=False, return_tensors="pt")
    patches, grid = qwen_vision_patches(images, processor)
    torch.testing.assert_close(patches, expected["pixel_values"], rtol=0, atol=1e-6)
    assert torch.equal(grid, expected["image_grid_thw"])
