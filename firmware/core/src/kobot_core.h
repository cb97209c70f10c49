// The portable core of the Kobot microcontroller firmware (protocol v1, docs/mcu-protocol.md).
// Include this one header from a board layer.
#ifndef KOBOT_CORE_H
#define KOBOT_CORE_H

#include "board.h"
#include "cobs.h"
#include "crc16.h"
#include "firmware.h"
#include "protocol.h"
#include "receiver.h"
#include "wheels.h"

#endif
