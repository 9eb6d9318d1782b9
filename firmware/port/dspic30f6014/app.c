/* app.c -- see app.h. */
#include "app.h"

#include "hal.h"
#include "robot_limits.h"
#ifdef FISH_AUTHENTICATED
#include "robot_key.h" /* generated outside the repository: python -m fishlab.hardware.firmware --key-header */
#endif

int app_init(fc_core *core)
{
    static const fc_limits limits = FISH_ROBOT_LIMITS_INIT;
    int rc;
    hal_init();
    rc = fc_core_init(core, &limits);
#ifdef FISH_AUTHENTICATED
    if (rc == 0) {
        static const uint8_t key[FC_KEY_LEN] = FISH_LINK_KEY_INIT;
        rc = fc_core_set_key(core, key, sizeof key) == 0 ? 0 : -8;
    }
#endif
    return rc;
}

void app_step(fc_core *core)
{
    uint8_t byte;
    uint16_t n;
    while (hal_rx_pop(&byte)) {
        (void)fc_core_push(core, byte, NULL);
    }
    n = hal_take_ticks();
    if (n > 0) {
        while (n-- > 0) {
            fc_core_tick(core, FC_PWM_PERIOD_US);
        }
        hal_pwm_set(0, fc_core_pulse_q4(core, 0));
        hal_pwm_set(1, fc_core_pulse_q4(core, 1));
    }
    if (fc_core_status_due(core)) {
        uint8_t frame[FC_STATUS_OUT_MAX];
        size_t len;
        fc_core_set_supply(core, hal_supply_mv());
        len = fc_core_status_frame(core, frame, sizeof frame);
        (void)hal_uart_write(frame, len);
    }
}
