/* The few STM32F446RE registers this port uses (RM0390), written out: Debian ships no
 * vendor headers. Addresses and bits from RM0390 rev 6; not tested on hardware here. */
#ifndef BOARD_H
#define BOARD_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

#define CORE_CLOCK_HZ 16000000u   /* HSI, no PLL: enough for a 1 kHz loop and 1 Mbit/s CAN */

/* RCC */
#define RCC_BASE 0x40023800u
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30u)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40u)
#define RCC_AHB1ENR_GPIOAEN (1u << 0)
#define RCC_AHB1ENR_GPIOBEN (1u << 1)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM3EN (1u << 1)
#define RCC_APB1ENR_TIM4EN (1u << 2)
#define RCC_APB1ENR_TIM5EN (1u << 3)
#define RCC_APB1ENR_CAN1EN (1u << 25)

/* GPIO */
#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIO_MODER(base) REG32((base) + 0x00u)
#define GPIO_PUPDR(base) REG32((base) + 0x0Cu)
#define GPIO_AFRL(base) REG32((base) + 0x20u)
#define GPIO_AFRH(base) REG32((base) + 0x24u)

/* General-purpose timers (TIM2..TIM5 share the layout) */
#define TIM2_BASE 0x40000000u
#define TIM3_BASE 0x40000400u
#define TIM4_BASE 0x40000800u
#define TIM5_BASE 0x40000C00u
#define TIM_CR1(base) REG32((base) + 0x00u)
#define TIM_SMCR(base) REG32((base) + 0x08u)
#define TIM_CCMR1(base) REG32((base) + 0x18u)
#define TIM_CCER(base) REG32((base) + 0x20u)
#define TIM_CNT(base) REG32((base) + 0x24u)
#define TIM_PSC(base) REG32((base) + 0x28u)
#define TIM_ARR(base) REG32((base) + 0x2Cu)
#define TIM_CCR1(base) REG32((base) + 0x34u)
#define TIM_EGR(base) REG32((base) + 0x14u)

/* bxCAN */
#define CAN1_BASE 0x40006400u
#define CAN_MCR REG32(CAN1_BASE + 0x000u)
#define CAN_MSR REG32(CAN1_BASE + 0x004u)
#define CAN_TSR REG32(CAN1_BASE + 0x008u)
#define CAN_RF0R REG32(CAN1_BASE + 0x00Cu)
#define CAN_IER REG32(CAN1_BASE + 0x014u)
#define CAN_BTR REG32(CAN1_BASE + 0x01Cu)
#define CAN_TIR(n) REG32(CAN1_BASE + 0x180u + 0x10u * (n))
#define CAN_TDTR(n) REG32(CAN1_BASE + 0x184u + 0x10u * (n))
#define CAN_TDLR(n) REG32(CAN1_BASE + 0x188u + 0x10u * (n))
#define CAN_TDHR(n) REG32(CAN1_BASE + 0x18Cu + 0x10u * (n))
#define CAN_RI0R REG32(CAN1_BASE + 0x1B0u)
#define CAN_RDT0R REG32(CAN1_BASE + 0x1B4u)
#define CAN_RDL0R REG32(CAN1_BASE + 0x1B8u)
#define CAN_RDH0R REG32(CAN1_BASE + 0x1BCu)
#define CAN_FMR REG32(CAN1_BASE + 0x200u)
#define CAN_FM1R REG32(CAN1_BASE + 0x204u)
#define CAN_FS1R REG32(CAN1_BASE + 0x20Cu)
#define CAN_FFA1R REG32(CAN1_BASE + 0x214u)
#define CAN_FA1R REG32(CAN1_BASE + 0x21Cu)
#define CAN_F0R1 REG32(CAN1_BASE + 0x240u)
#define CAN_F0R2 REG32(CAN1_BASE + 0x244u)

/* Cortex-M4 core */
#define SYST_CSR REG32(0xE000E010u)
#define SYST_RVR REG32(0xE000E014u)
#define SYST_CVR REG32(0xE000E018u)
#define NVIC_ISER0 REG32(0xE000E100u)
#define CAN1_RX0_IRQN 20u

#endif
