/* UART0 at BAUD 8N1 (U2X), interrupt driven: 64-byte receive ring, 256-byte transmit ring. */
#ifndef AIRDAMPER_UART_H
#define AIRDAMPER_UART_H

#include <stdint.h>

void uart_init(void);
/* Next received byte, or -1. */
int16_t uart_getc(void);
/* Free space in the transmit ring [bytes]. */
uint8_t uart_tx_free(void);
/* Queue ``n`` bytes (caller checked uart_tx_free() >= n). */
void uart_write(const uint8_t *data, uint8_t n);
extern volatile uint8_t uart_rx_overruns;
/* Set when a line did not fit: the transmit interrupt posts EVENT_TX once half the ring is free. */
extern volatile uint8_t uart_tx_waiting;

#endif
