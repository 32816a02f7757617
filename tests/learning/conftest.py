"""One torch thread: the test machine is shared, and intra-op threads only contend there
(tiny tensors gain nothing from them)."""

import torch

torch.set_num_threads(1)
