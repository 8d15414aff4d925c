/* The abs-rig firmware on an ST NUCLEO-F446RE: the core (firmware/core/abs_rig_fw.c) with
 * this board's encoders, PWM outputs, CAN and 1 ms timer around it (docs/firmware.md,
 * "Bringing up your rig", has the wiring). Not tested on hardware here.
 *
 * Road encoder: TIM5 (PA0/PA1), upper wheel: TIM2 (PA15/PB3), both 32-bit, encoder mode x4.
 * Brake PWM: TIM3 CH1 (PB4); drive PWM: TIM4 CH1 (PB6); 4095 counts a period.
 * CAN1 on PA11/PA12 at 1 Mbit/s; SysTick every 1 ms. */
#include <stdbool.h>
#include <stdint.h>

#include "abs_rig_fw.h"
#include "abs_rig_fw_limits.h"
#include "board.h"

static abs_rig_fw fw;
static volatile uint32_t ms_count;  /* SysTick periods since reset */

/* The microsecond clock the core wants: 32 bits, wrapping. */
static uint32_t now_us(void)
{
    uint32_t ms, val;
    do {
        ms = ms_count;
        val = SYST_CVR;
    } while (ms != ms_count);
    uint32_t elapsed = (SYST_RVR - val) / (CORE_CLOCK_HZ / 1000000u);
    return ms * 1000u + elapsed;
}

static void pin_af(uint32_t port, uint32_t pin, uint32_t af)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * pin))) | (2u << (2u * pin));
    if (pin < 8u) {
        GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4u * pin))) | (af << (4u * pin));
    } else {
        GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4u * (pin - 8u)))) | (af << (4u * (pin - 8u)));
    }
}

static void encoder_init(uint32_t tim)
{
    TIM_SMCR(tim) = 3u;                 /* SMS = 011: encoder mode 3, both edges of both inputs */
    TIM_CCMR1(tim) = (1u << 0) | (1u << 8);  /* CC1S = TI1, CC2S = TI2 */
    TIM_CCER(tim) = 0u;
    TIM_ARR(tim) = 0xFFFFFFFFu;         /* the whole 32 bits: the counter wraps as the contract's */
    TIM_CNT(tim) = 0u;
    TIM_CR1(tim) = 1u;
}

static void pwm_init(uint32_t tim)
{
    TIM_PSC(tim) = 0u;
    TIM_ARR(tim) = ABS_RIG_FW_PWM_LEVELS - 1u;  /* 3.9 kHz at 16 MHz */
    TIM_CCR1(tim) = 0u;
    TIM_CCMR1(tim) = (6u << 4) | (1u << 3);     /* PWM mode 1, preload */
    TIM_CCER(tim) = 1u;
    TIM_EGR(tim) = 1u;
    TIM_CR1(tim) = (1u << 7) | 1u;
}

static void set_outputs(const abs_rig_fw_output *out)
{
    /* duty = CCR / (ARR + 1): 4095 counts is full duty */
    TIM_CCR1(TIM3_BASE) = out->brake_pwm;
    TIM_CCR1(TIM4_BASE) = out->drive_pwm;
}

static bool can_send(const abs_rig_fw_frame *frame)
{
    uint32_t tsr = CAN_TSR;
    for (uint32_t box = 0; box < 3u; box++) {
        if (tsr & (1u << (26u + box))) {        /* TMEx: mailbox empty */
            CAN_TDTR(box) = 8u;
            CAN_TDLR(box) = (uint32_t)frame->data[0] | (uint32_t)frame->data[1] << 8 | (uint32_t)frame->data[2] << 16
                            | (uint32_t)frame->data[3] << 24;
            CAN_TDHR(box) = (uint32_t)frame->data[4] | (uint32_t)frame->data[5] << 8 | (uint32_t)frame->data[6] << 16
                            | (uint32_t)frame->data[7] << 24;
            CAN_TIR(box) = (frame->id << 21) | 1u;   /* standard ID, TXRQ */
            return true;
        }
    }
    return false;  /* all three busy: the frame is lost, as one lost on the wire (the controller counts it) */
}

static void send_output(const abs_rig_fw_output *out)
{
    for (uint32_t i = 0; i < out->n_frames; i++) {
        (void)can_send(&out->frames[i]);
    }
    set_outputs(out);
}

static void can_init(void)
{
    CAN_MCR = 1u;                            /* INRQ: initialisation request */
    while ((CAN_MSR & 1u) == 0u) {
    }
    /* 1 Mbit/s at 16 MHz APB1: prescaler 1, 1 + 13 + 2 = 16 quanta, sample point 87.5 % */
    CAN_BTR = (0u << 0) | (12u << 16) | (1u << 20) | (0u << 24);
    CAN_FMR = 1u;                            /* filter init */
    CAN_FM1R = 0u;                           /* filter 0 in mask mode */
    CAN_FS1R = 1u;                           /* 32-bit */
    CAN_FFA1R = 0u;                          /* to FIFO 0 */
    CAN_F0R1 = 0u;
    CAN_F0R2 = 0u;                           /* every frame: the core counts foreign ones */
    CAN_FA1R = 1u;
    CAN_FMR = 0u;
    CAN_IER = 1u << 1;                       /* FMPIE0 */
    CAN_MCR = 0u;                            /* leave initialisation, normal mode */
    while (CAN_MSR & 1u) {
    }
    NVIC_ISER0 = 1u << CAN1_RX0_IRQN;
}

void SysTick_Handler(void)
{
    ms_count++;
    abs_rig_fw_output out;
    abs_rig_fw_tick(&fw, now_us(), TIM_CNT(TIM2_BASE), TIM_CNT(TIM5_BASE), &out);
    send_output(&out);
}

void CAN1_RX0_IRQHandler(void)
{
    while (CAN_RF0R & 3u) {                  /* FMP0: frames pending */
        uint32_t t_us = now_us();
        uint32_t wheel = TIM_CNT(TIM2_BASE), road = TIM_CNT(TIM5_BASE);  /* sampled as it arrived */
        uint32_t rir = CAN_RI0R, len = CAN_RDT0R & 0xFu, lo = CAN_RDL0R, hi = CAN_RDH0R;
        CAN_RF0R = 1u << 5;                  /* RFOM0: release the FIFO slot */
        uint8_t data[8] = {(uint8_t)lo, (uint8_t)(lo >> 8), (uint8_t)(lo >> 16), (uint8_t)(lo >> 24),
                           (uint8_t)hi, (uint8_t)(hi >> 8), (uint8_t)(hi >> 16), (uint8_t)(hi >> 24)};
        uint32_t id = (rir & (1u << 2)) ? 0xFFFFFFFFu : rir >> 21;  /* an extended frame is never the contract's */
        abs_rig_fw_output out;
        abs_rig_fw_on_frame(&fw, id, data, len > 8u ? 8u : len, t_us, wheel, road, &out);
        send_output(&out);
        abs_rig_fw_note_reply_delay(&fw, now_us() - t_us);
    }
}

int main(void)
{
    static const abs_rig_fw_limits limits = ABS_RIG_FW_LIMITS;
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOAEN | RCC_AHB1ENR_GPIOBEN;
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_TIM3EN | RCC_APB1ENR_TIM4EN | RCC_APB1ENR_TIM5EN
                   | RCC_APB1ENR_CAN1EN;
    pin_af(GPIOA_BASE, 0u, 2u);              /* TIM5 CH1, CH2 */
    pin_af(GPIOA_BASE, 1u, 2u);
    pin_af(GPIOA_BASE, 15u, 1u);             /* TIM2 CH1 */
    pin_af(GPIOB_BASE, 3u, 1u);              /* TIM2 CH2 */
    pin_af(GPIOB_BASE, 4u, 2u);              /* TIM3 CH1: brake */
    pin_af(GPIOB_BASE, 6u, 2u);              /* TIM4 CH1: drive */
    pin_af(GPIOA_BASE, 11u, 9u);             /* CAN1 RX, TX */
    pin_af(GPIOA_BASE, 12u, 9u);
    pwm_init(TIM3_BASE);                     /* outputs at 0 before anything else runs */
    pwm_init(TIM4_BASE);
    encoder_init(TIM2_BASE);
    encoder_init(TIM5_BASE);
    if (abs_rig_fw_init(&fw, &limits) != 0) {
        for (;;) {                           /* limits out of order: outputs stay 0, nothing is sent */
        }
    }
    can_init();
    SYST_RVR = CORE_CLOCK_HZ / 1000u - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 7u;                           /* core clock, interrupt, enable */
    for (;;) {
        __asm__ volatile("wfi");
    }
}
