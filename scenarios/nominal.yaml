# The reference scene. Every other shipped scenario starts from it (base: nominal)
# and changes only what it is about; `fetchbench scenarios --show nominal` prints
# all the defaults.
name: nominal
description: One lightly dusty tube in the arm's workspace, sun well up, scattered rocks; Mars gravity (3.721 m/s2).
