"""The T3 network: per-sensor ViT encoders, one shared ViT trunk, per-task decoders.

`layers` (position embeddings, patches, attention, encoder, trunk), `mae` (phase I: masking, targets, MAE decoder,
losses), `heads` (task decoders and their specs), `network` (T3, build_t3). The public names are re-exported here:
`from tacsim.t3.model import build_t3`.
"""
from tacsim.t3.model.heads import (DECODER_TYPES, DROPOUT, MLP_HIDDEN, POOLS, POSE_HIDDEN, DenseDecoder, MLPDecoder,
                                   PoseDecoder, check_decoder_spec, make_decoder)
from tacsim.t3.model.layers import (DEFAULT_IMG_SIZE, ENCODER_DEPTH, MASK_RATIO_RANGE, MLP_RATIO, PATCH, SIZES,
                                    TRUNK_DEPTH, Attention, Encoder, Trunk, patchify, random_masking,
                                    resize_pos_embed, sincos_pos_embed, unpatchify)
from tacsim.t3.model.mae import (CONTACT_ENERGY, DEFAULT_MASK_RATIO, MAE_LOSSES, MAE_MASKINGS, MAE_WIDTH,
                                 PRINT_FLAT_WEIGHT, MAEDecoder, contact_patches, locate_loss, locate_target, mae_loss,
                                 mae_patch_errors, mae_reconstruction, print_energy, print_keep_first, print_target)
from tacsim.t3.model.network import T3, build_t3, param_counts

__all__ = [n for n in dir() if not n.startswith("_") and n not in {"heads", "layers", "mae", "network"}]
