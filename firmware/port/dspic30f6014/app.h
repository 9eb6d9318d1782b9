/* app.h -- the robot's main loop body, shared by main.c (target) and the host test. */
#ifndef FISH_APP_H
#define FISH_APP_H

#include "fishcore.h"

/* Initialise the peripherals and the core with the robot's limits (robot_limits.h) and, built
 * with FISH_AUTHENTICATED, its link key (robot_key.h, FISH_LINK_KEY_INIT); returns fc_core_init's
 * result (0 = ready; -8: the key was refused). */
int app_init(fc_core *core);
/* One pass of the main loop: received bytes -> core; pending 20 ms ticks -> fc_core_tick and
 * the servo pulses; a status frame when due. */
void app_step(fc_core *core);

#endif
