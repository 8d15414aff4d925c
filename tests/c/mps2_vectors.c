/* The Cortex-M vector table for the emulated board: the reset goes to newlib's _start. */
#include <stdint.h>

extern uint32_t __stack;
void _start(void);

void Reset_Handler(void)
{
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;  /* CPACR: the FPU on (the build is hard-float) */
    __asm__ volatile("dsb\n isb");
    _start();
}

static void Fault_Handler(void)
{
    for (;;) {  /* a fault: the test's timeout ends qemu */
    }
}

typedef void (*vector)(void);

__attribute__((section(".vectors"), used)) static const vector vectors[16] = {
    (vector)(uintptr_t)&__stack, Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler,
};
